"""Harnesses that wire the products together: closed-loop sim, solver bench, the HIL demo, plant side.

Only this package (and the command modules above it) imports both the gateway and ``plant_emulator``.

Modules:
    sim                 closed loop without CAN: controller + plant (a plant profile applied)
    sensor_link         the gateway's feedback path without a bus (codec round trip -> StateEstimator)
    bench               solver benchmark on a recorded trajectory
    report              metrics.json and plots of a run
    demo                end-to-end HIL run: service + plant emulator + perception stand-in
    plant_side          the plant half of the demo (emulator + scripted faults), in-process or a process
    perception_standin  obstacle events from the scenario's ground truth, published like perception
    sweep               campaigns: many sim/demo runs over plant draws, seeds and settings (local pool, Ray)
"""
