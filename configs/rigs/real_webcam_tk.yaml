# A low-cost rig: a USB webcam (sRGB output), a second monitor driven by a full-screen Tk
# window, a turntable turned by hand in 30-degree steps. Use with
#   torchrecon acquire PLAN --config configs/rigs/real_webcam_tk.yaml --out CAPTURE
# after calibrating (docs/rig.md) into rig.json. Any key can be overridden by a flag.
camera: "opencv:0?width=1920&height=1080&response=srgb&flush=3"
display: "tk:1"                 # screen 1 as listed by `xrandr --listmonitors`
turntable: "manual:?step=30&timeout=900"
rig: rig.json                   # written by `torchrecon calibrate ...`
settle: 0.3                     # seconds: monitor response + webcam frame latency
burst: 4                        # average 4 frames per photograph (noise / 2)
exposure: null                  # driver units for OpenCV; set after the exposure check
timeout: 10
encoding: png16
