"""Deploying ttrl on the paper's real arm (section IV) and on its digital twin.

``robot`` imports ``ttrl``; ``ttrl`` never imports ``robot``. Layers, bottom up:

- :mod:`robot.config`: the hardware settings (``conf/robot/hardware/*.yaml``);
- :mod:`robot.drivers`: cameras (OpenCV, GenICam, replay) and the joint-motor bus (pyserial,
  with the wire format in :mod:`robot.drivers.protocol` and a loopback motor bus);
- :mod:`robot.supervisor`: the safety supervisor every command passes;
- :mod:`robot.control`: the 200 Hz waypoint streamer with loop timing;
- :mod:`robot.episode_log`: the crash-safe log of every stroke;
- :mod:`robot.twin`: the PyBullet twin behind the same driver and camera interfaces;
- :mod:`robot.play`, :mod:`robot.finetune`: the entry points (``python -m robot.play``).
"""

from __future__ import annotations
