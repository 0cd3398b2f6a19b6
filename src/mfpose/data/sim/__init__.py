"""The simulated collection: a Panda in PyBullet (:mod:`.scene`) as a robot of :mod:`mfpose.robot` (:mod:`.robot`)."""

from mfpose.data.sim.robot import CollectionError, SimCamera, SimRobot

__all__ = ["CollectionError", "SimCamera", "SimRobot"]
