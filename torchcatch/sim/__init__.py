"""Simulation: MJCF assets, the torchcatch hand, the IIWA arm, objects, throws and hold trials.

Submodules are imported explicitly (``from torchcatch.sim.robot import build_scene``) because robosuite,
which :mod:`torchcatch.sim.hand` and :mod:`torchcatch.sim.robot` use, takes seconds to import.

* :mod:`torchcatch.sim.hand` - the hand as a robosuite gripper (``TorchcatchHand``), finger synergy.
* :mod:`torchcatch.sim.robot` - IIWA + hand model, standalone MJCF for the kinematics, scenes, control.
* :mod:`torchcatch.sim.hold` - hold trials (a closed hand keeps an object while the arm moves).
* :mod:`torchcatch.sim.objects` - the five thrown objects.
"""
