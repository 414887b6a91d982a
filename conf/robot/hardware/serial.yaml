# Your robot: the paper's arm (conf/robot/paper_arm.yaml) on its motor bus, two cameras.
# Every key, its unit and default: robot/config.py (HardwareConfig, registered as
# robot/hardware/base_hardware). Select with `python -m robot.play hardware=serial`.
defaults:
  - base_hardware
  - _self_

name: serial
driver:
  kind: serial
  port: /dev/ttyUSB0      # or COM3, rfc2217://host:port, ... (any pyserial URL)
  baudrate: 1000000
cameras:                  # the paper's two ceiling cameras (IV-A): 1280 x 800 at 83 fps
  - {kind: opencv, source: "0", width: 1280, height: 800, fps: 83.0, exposure_us: 6500.0}
  - {kind: opencv, source: "1", width: 1280, height: 800, fps: 83.0, exposure_us: 6500.0}
