"""The rig's Dynamixel motor bus (two X-series servos, Protocol 2.0, over dynamixel-sdk).

Modules (import what you use; nothing is imported here):

* :mod:`daemon.motors.base`: the ``MotorBus`` protocol and ``MoveResult`` (contract).
* :mod:`daemon.motors.config`: ``load_rig_config(path=None) -> MotorRigConfig``
  (firmware_config/motors/rig.toml, validated before any motor is touched).
* :mod:`daemon.motors.driver`: ``DynamixelBus(config, *, port=None)``, the real driver.
* :mod:`daemon.motors.errors`: typed errors under ``daemon.errors.MotorError``.
* :mod:`daemon.motors.control_table`: model control tables (firmware_config/motors/*.toml).
* :mod:`daemon.motors.scan`: ``scan_bus(port)``, broadcast PING at each baud rate.
* :mod:`daemon.motors.bus_io`, :mod:`daemon.motors.port`: SDK calls with retries;
  a PortHandler that waits in select() instead of spinning.

The emulator the same driver runs against is :mod:`daemon.sim.dxl_emulator`.
"""
