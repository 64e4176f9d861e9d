"""CAN traces: record, play back, decode into physical signals, and re-check the controller against them.

Modules (docs/traces.md):
    record: :class:`TraceRecorder`, a python-can Listener writing any python-can format with rotation.
    busmap: the bus mapping (channel -> bus names -> DBC files) every trace keeps with it.
    socketcan_rx: raw SocketCAN reception with receive time stamps and the kernel's drop count.
    tracefile: reading traces (every python-can format, candump -l, can.logger output) with clear errors.
    busspec: ``--channel [RECORDED=][IFACE:]CHANNEL`` command-line bus specifications.
    play: put a trace back on a bus with its original timing (monotonic clock), like ``canplayer``.
    decode: every frame through the codec into SI signals (CSV, PNG plots), bad frames with the reason;
        ``trace_buses``: a trace's channels against the configuration (its bus map retargets the buses).
    replay_check: re-run the gateway's controller on a trace's feedback, compare with its commands.
    obstacle_log: the accepted obstacle events recorded next to a trace, and their replay.
    telemetry: a gateway hook writing the run's telemetry (MCAP + wide CSV) from the cycle records.
    mcap_writer: the MCAP files: telemetry topics (foxglove schemas, JSON) and ``decode -o out.mcap``.
    progress: a small progress bar on a terminal, silent otherwise.
    cli_*: the ``record``, ``play``, ``decode`` and ``replay-check`` commands.
"""
