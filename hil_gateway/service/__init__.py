"""The gateway service: the control cycle over CAN, obstacle events and status over zenoh (docs/service.md).

Modules:
    gateway        the control cycle: the named steps as orchestration, the cycle record to the hooks
    feedback       frames -> state: decode dispatch, stream ages, leg forward kinematics, EMCY
    commands       command -> frames: torque and cylinder RPDOs, the GATEWAY_STATUS frame
    intake         zenoh inboxes -> obstacle table, liveliness, operator commands
    mission        mission clock, controlled-stop torque, shut-down ramp
    status         the status JSON message, supervisor mode -> status frame Mode
    record         CycleRecord handed to hooks after each cycle; CycleState, a cycle's working memory
    supervisor     safe-stop state machine
    cia402_master  CiA 402 / NMT master side: start-up, fault reset, shut-down
    scheduler      absolute-deadline cycle scheduler and lockstep clock, jitter statistics
    config         [service] and [zenoh] of gateway.toml
    runner         assembly, the loop, signal handlers
"""
