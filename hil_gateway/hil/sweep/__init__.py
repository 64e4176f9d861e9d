"""Robustness and tuning campaigns: many closed-loop runs over plant tolerances, seeds and settings.

Modules:
    spec      sweep files, seeds and draws, the expansion into one task per run
    plant     apply_plant_draws: a run's draws -> the sim's plant (the one place they are mapped)
    task      run_task: one run (sim or lockstep demo) -> its record and files; runs on any engine
    engines   LocalEngine (worker processes, default) and RayEngine (a Ray cluster)
    campaign  run_sweep (runs.jsonl streaming, resume), rerun of one seed
    summary   summary.json, the settings table and the plots
"""
