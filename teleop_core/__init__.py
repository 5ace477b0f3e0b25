"""Pure control library: wave variables, channel energy, predictors, models, the simulator.

Only numpy and the standard library: no clocks, sockets or threads. Every function works on
arrays with a leading batch axis (one case live, N cases in the bench); the channel axis is last
and has length 2 (index 0 = longitudinal speed, 1 = steering / yaw rate).
"""

SPEED = 0
STEERING = 1
N_CHANNELS = 2
