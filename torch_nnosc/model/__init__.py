"""The arm: its MuJoCo-compiled description, kinematics, rigid-body and task-space dynamics (eqs. 1-5).

Nothing here steps a simulation or talks to a robot; :mod:`torch_nnosc.sim` does.
"""
