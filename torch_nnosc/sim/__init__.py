"""The simulated arm (MuJoCo), the only plant this package steps; its C friction helper.

The robot interface (:mod:`torch_nnosc.hardware`) puts it behind ``read``/``write`` as ``sim://``.
"""
