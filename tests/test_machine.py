"""The description of the machine that results files record beside their figures."""

import importlib.metadata
import json
import os
import platform

import torch

import torch_nnosc
from torch_nnosc._machine import describe


def test_describe_names_the_libraries_and_the_cpu():
    d = describe()
    assert json.loads(json.dumps(d)) == d  # plain data
    assert d["torch"] == torch.__version__
    assert d["torch_nnosc"] == torch_nnosc.__version__
    assert d["python"] == platform.python_version()
    assert d["mujoco"] and d["pytorch_kinematics"] and d["numpy"]
    # the instruction set torch dispatches to: what makes long runs' maxima machine-specific
    assert d["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and d["cpu_capability"]
    assert d["cpus"] == os.cpu_count() and d["torch_threads"] == torch.get_num_threads()
    assert isinstance(d["cpu"], str) and d["cpu"]


def test_helpers_say_none_for_what_is_not_there():
    from torch_nnosc._machine import cpuinfo, distribution_version

    assert distribution_version("torch") == importlib.metadata.version("torch")
    assert distribution_version("no-such-distribution-nnosc") is None
    assert cpuinfo("no such key in cpuinfo") is None
