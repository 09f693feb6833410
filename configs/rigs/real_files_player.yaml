# The monitor is driven by another program or machine (a video player, a web page, a phone):
# torchrecon writes each image into the shared folder and waits for the player to write the
# image number into `shown` (handshake in docs/rig.md). The object stays fixed.
camera: "opencv:0?response=linear"   # a machine-vision camera with gamma off
display: "files:/srv/monitor-share?rows=1080&cols=1920&timeout=30&bits=8"
turntable: null
rig: rig.json
settle: 0.5
burst: 1
timeout: 10
encoding: png16
