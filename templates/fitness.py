#!/usr/bin/env python3
"""The original's example fitness function, ported to dse by deleting its rclpy lines.

Run it with:  dse test-fit --fitness-file fitness.py   (or dse test-eval GENOME --fitness-file fitness.py)

Collision: any valid lidar return (not 0.0, which is "too close to measure") within 0.2 m.
The fitness grows by 1 every fitness_updater() call (every time_cycle s) without a collision.
"""

from dse_cli.fitness import FitnessFunction


# Calculates the fitness of an individual from start to stop
class MyFitnessFunction(FitnessFunction):
    def __init__(self):
        super().__init__("my_fitness_function")

        # TODO: declare additional parameters
        self.params["time_cycle"] = self.declare_parameter("time_cycle", 0.1).value
        self.reset()

    def reset(self):
        # TODO: reset values
        self.fitness = 0.0
        self.collision = False

    def fitness_updater(self):
        # TODO: use collected values to calculate fitness
        if not self.collision:
            self.fitness += 1

    # TODO: handle messages from subscriptions

    def scan_handler(self, msg):
        if not self.running:
            return
        # TODO: use message data to update values
        for val in msg.ranges:
            if val != 0.0 and val <= 0.2:
                self.collision = True
                return

    def odom_handler(self, msg):
        if not self.running:
            return
        # TODO: use message data to update values
