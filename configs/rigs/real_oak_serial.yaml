# A Luxonis OAK colour camera (depthai v3, `pip install 'torchrecon[oak]'`), a monitor on
# screen 1 and a stepper turntable on a serial port speaking the protocol of docs/rig.md.
#   torchrecon acquire PLAN --config configs/rigs/real_oak_serial.yaml --out CAPTURE
camera: "oak:?socket=CAM_A&width=1920&height=1080&exposure=0.02&iso=100&response=srgb"
display: "tk:1?frames=3&hz=60"
turntable: "serial:/dev/ttyUSB0?baud=115200&timeout=60&home=1"
rig: rig.json
angles_deg: [0, 45, 90, 135, 180, 225, 270, 315]
settle: 0.15
burst: 2
timeout: 15
encoding: png16
