"""The world the robot drives in: scenarios, reference path and time law, obstacles, grade, origin.

Modules:
    scenario   scenario TOML files -> Scenario (path, obstacles, grade, surface, origin, initial state)
    path       piecewise line/arc reference path: pose_at(s), project(X, Y)
    speed      trapezoidal time law s(t) along the path
    obstacles  ObstacleEvent, the perceived-obstacle value type
    geodesy    WGS-84 <-> local ENU (the scenario origin)
"""
