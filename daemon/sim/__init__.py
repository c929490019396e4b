"""The emulated rig of ``--sim``, in one place.

* :mod:`daemon.sim.rig`: :class:`~daemon.sim.rig.SimRig`, the emulated rig the daemon
  runs against: the motor emulator in its own process, the real driver on its pty, and
  simulated cameras at the read-back pose.
* :mod:`daemon.sim.camera`: :class:`~daemon.sim.camera.SimCamera`, the simulated D415
  (the real camera's driver, :class:`daemon.camera.driver.CameraDriver`, with a rendered
  frame source).
* ``dxl_*``: the Dynamixel Protocol 2.0 emulator (packets, motors, profiles, faults).
* :mod:`~daemon.sim.scene`, :mod:`~daemon.sim.d415_noise`,
  :mod:`~daemon.sim.software_device`: ray-casting, the D415 noise model and the frames
  fed to pyrealsense2; :mod:`~daemon.sim.catalogue`, :mod:`~daemon.sim.mounting`,
  :mod:`~daemon.sim.user_mesh`: the objects on the rod.

This package builds on :mod:`daemon.camera` and :mod:`daemon.motors`; they never import
it (an import-linter contract in ``pyproject.toml``).
"""
