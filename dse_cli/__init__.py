"""dse: driving swarm evolution — evolve FSM controllers for TurtleBot3 robots in headless PyBullet."""

__version__ = "0.2.0"
