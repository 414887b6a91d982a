"""Hardware behind small interfaces: cameras (:mod:`robot.drivers.camera`) and the joint
motors (:class:`robot.supervisor.ArmDriver`: :mod:`robot.drivers.serial_arm` over pyserial, its
wire format in :mod:`robot.drivers.protocol`, the simulated bus :mod:`robot.drivers.loopback`)."""

from __future__ import annotations
