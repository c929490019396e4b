"""A capture session: the options, what is on disk, the loop and its stop requests.

* :mod:`daemon.session.config`: :class:`~daemon.session.config.SessionConfig` (the options
  of ``nbv-capture run``) and the session directory.
* :mod:`daemon.session.resume`: what a session holds on disk, the repair of the segments
  a crash left unfinished, and the refusal of other settings.
* :mod:`daemon.session.loop`: :class:`~daemon.session.loop.CaptureSession`, the sampling
  loop (pipelined writes, failed poses, status); its outcome in
  :mod:`daemon.session.result`, where the captures go in :mod:`daemon.session.writer`.
* :mod:`daemon.session.stop`: :class:`~daemon.session.stop.StopRequest` and the
  SIGTERM/SIGINT handlers.
* :mod:`daemon.session.episode`: the episodes of ``nbv-capture serve``
  (:class:`~daemon.session.episode.LiveSession`).
* :mod:`daemon.session.progress`, :mod:`daemon.session.memory`: the progress bar and
  the heap trim of long runs.

The locks, signals and devices around a running session are built by
:func:`daemon.running.running_capture`.
"""
