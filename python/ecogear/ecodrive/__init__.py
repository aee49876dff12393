"""The eco-drive problem: predictive cruise with predictive shifting. The speed may move
within a band around the set speed and the gear is chosen with it, from the slope and the
speed limits of the road ahead, along distance (the paper's named next step: an MIMPC with
continuous and integer controls and state constraints).

- physics: one step of Δs from v0 to v1 in every gear (the vehicle's own force and motor
  model, ecogear.vehicle), and what a gear can reach.
- mission: a route as the ECU's horizon sees it: per step the grade and the speed limit,
  stops, the set speed, and the band the controller may use.
- dp: the exact optimum of a window (the MPC's own) and of a whole mission (the bound).
- sim: the closed loop along distance; the plant integrates the controller's decision with
  the same model; stops and what is outside the controller's authority follow the driver
  model.
- baselines: cruise control and a VECTO-style PCC rule, each with eco-map's gears.
"""
