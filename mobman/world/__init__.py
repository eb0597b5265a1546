"""The simulated world: plants (:mod:`mobman.world.plant`, the Pinocchio one and the MuJoCo
one with its scene and assets), the environment and its lasers, the fault channel, the
recorder, the loop (:mod:`mobman.world.simulation`) and the safety measures of a run.
"""

__all__: list[str] = []  # the modules are the interface; pdoc lists them one by one
