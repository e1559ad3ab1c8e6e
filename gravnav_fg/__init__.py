"""gravnav_fg: gravity-aided passive inertial navigation research toolkit.

SINS/log/gravimeter simulation, the paper's 10-state EKF (Zhu, Cai, Lu, "The Simulation
Research on SINS/Log/Gravity Passive Integrated Navigation System") and a GTSAM factor-graph
smoother, compared on identical saved sensor streams.
"""

__version__ = "0.1.0"
