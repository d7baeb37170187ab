"""The simulated arm (MuJoCo), the only plant this package steps; its C friction helper.

A hardware interface will live beside this subpackage, behind the same ``read``/``write`` shape.
"""
