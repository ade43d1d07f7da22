"""The simulators as LeRobot robots: ``--robot.type=idbf_nav_sim`` and ``--robot.type=idbf_driving_sim``.

Importing this package registers both ``RobotConfig`` types (``lerobot_policy_idbf`` does it for every
LeRobot script); ``make_robot_from_config`` then finds ``NavSimRobot`` / ``DrivingSimRobot`` here by the
config's class name. The simulators themselves are built on ``connect()``.
"""

from idbf_lr.robots.config_sim import DrivingSimRobotConfig, NavSimRobotConfig, SimRobotConfig
from idbf_lr.robots.sim_robot import DrivingSimRobot, NavSimRobot, SimCamera, SimRobot

__all__ = [
    "DrivingSimRobot",
    "DrivingSimRobotConfig",
    "NavSimRobot",
    "NavSimRobotConfig",
    "SimCamera",
    "SimRobot",
    "SimRobotConfig",
]
