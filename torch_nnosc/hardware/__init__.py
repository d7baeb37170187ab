"""Real arms: the robot interface, the simulated and Franka robots behind it, the safety layer,
the motion plan of a run, the online loop and its flight recorder.

Layer: above :mod:`torch_nnosc.sim` (the simulated robot steps its plant), below the workflow. Only
the robot modules (``simulated``, ``franka``) talk to a plant or an arm.
"""
