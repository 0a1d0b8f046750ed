"""Numbers the paper leaves open, fixed once here (see docs in README, 'Defaults').

Everything is a parameter somewhere else; these are only the defaults, in SI units.
"""

SENSING_ALTITUDE = 4.0      # m, the camera's optimal altitude h~
SENSING_BAND = 0.5          # m, observing while |z - h~| <= this
SENSING_MAX_TILT_DEG = 25.0  # deg, observing only while the camera is this level
CAMERA_FOV_DEG = 90.0       # deg, full field of view: footprint radius h tan(fov/2)
ROOF_CLEARANCE = 2.0        # m, altitude kept above a roof when crossing it
MIN_STREET_WIDTH = 4.0      # m, narrowest street a 1 m drone must pass
PHYSICS_TIMESTEP = 0.004    # s, 250 Hz as in PX4's Gazebo worlds
TICK = 0.1                  # s, one planner/sensor/metric "time step" of the paper
U_MAX = 3.0                 # m/s, cruise speed
CLIMB_RATE = 2.5            # m/s, the controller's climb-rate limit
DESCENT_RATE = 1.5          # m/s, the controller's descent-rate limit
XY_ACCEL = 3.8              # m/s^2, the controller's horizontal braking
BRAKE_MARGIN = 0.7          # planners plan stops at this share of the controller's braking
EDGE_MARGIN = 1.0           # m, targets stay this far inside the map
