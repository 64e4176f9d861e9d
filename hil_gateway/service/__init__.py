"""The gateway service (issue 5): the control cycle over CAN, obstacle events and status over zenoh.

Modules:
    perception_schema  obstacle event JSON schema v1 (docs/perception.md): validate, encode, reject
    obstacles          thread-safe inbox of obstacle events and the tracked-obstacle table
    zenoh_link         zenoh session, obstacle / liveliness / command subscribers, status publisher
    supervisor         safe-stop state machine
    cia402_master      CiA 402 / NMT master side: start-up, fault reset, shut-down
    scheduler          absolute-deadline cycle scheduler and lockstep clock, jitter statistics
    estimator          state estimate x (10,) from INS, drive and cylinder feedback
"""
