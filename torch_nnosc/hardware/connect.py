"""Robot URLs: ``sim://`` (the simulated robot) and ``franka://HOST`` (a Franka through pylibfranka).

Query options: ``sim://?realtime=0`` steps as fast as it can (default: paced to the wall clock, as
the online config says); ``franka://HOST?realtime=1`` makes libfranka enforce real-time
scheduling (default off: ``RealtimeConfig.kIgnore``).
"""

from __future__ import annotations

from typing import Any, NamedTuple
from urllib.parse import parse_qs, urlsplit

from torch_nnosc.errors import ConfigError
from torch_nnosc.hardware.interface import RobotInterface
from torch_nnosc.model.robot import RobotDescription, load_robot

__all__ = ["RobotURL", "parse_url", "url_description", "connect"]

SCHEMES = ("sim", "franka")
_OPTIONS = {"sim": ("realtime",), "franka": ("realtime",)}


class RobotURL(NamedTuple):
    scheme: str
    host: str
    options: dict[str, bool]


def parse_url(url: str) -> RobotURL:
    """Split and check a robot URL; a bad one is a :class:`ConfigError` naming it."""
    if not isinstance(url, str) or "://" not in url:
        raise ConfigError(f"robot URL must look like franka://HOST or sim://, got {url!r}")
    parts = urlsplit(url)
    if parts.scheme not in SCHEMES:
        raise ConfigError(f"robot URL {url!r}: unknown scheme {parts.scheme!r} (known: franka://HOST, sim://)")
    host = parts.hostname or ""
    if parts.scheme == "franka" and not host:
        raise ConfigError(f"robot URL {url!r}: franka:// needs the robot's host (franka://172.16.0.2)")
    if parts.scheme == "sim" and (host or parts.path not in ("", "/")):
        raise ConfigError(f"robot URL {url!r}: sim:// takes no host or path (the robot is the checkpoint's)")
    options: dict[str, bool] = {}
    for key, values in parse_qs(parts.query, keep_blank_values=True).items():
        if key not in _OPTIONS[parts.scheme]:
            raise ConfigError(f"robot URL {url!r}: unknown option {key!r} (known: {', '.join(_OPTIONS[parts.scheme])})")
        if values[-1] not in ("0", "1", "true", "false"):
            raise ConfigError(f"robot URL {url!r}: {key} must be 0 or 1, got {values[-1]!r}")
        options[key] = values[-1] in ("1", "true")
    return RobotURL(parts.scheme, host, options)


def url_description(url: RobotURL, default: RobotDescription) -> RobotDescription:
    """The arm behind ``url`` without connecting to it: a Franka is the embedded ``fr3``; the
    simulated robot is ``default`` (the checkpoint's)."""
    return load_robot("fr3") if url.scheme == "franka" else default


def connect(
    url: RobotURL, description: RobotDescription, *, realtime: bool = True, **sim_kwargs: Any
) -> RobotInterface:
    """Open the robot of ``url`` (``description`` from :func:`url_description`); ``realtime`` and
    ``sim_kwargs`` (the plant's arguments) are for ``sim://``."""
    if url.scheme == "franka":
        from torch_nnosc.hardware.franka import FrankaRobot

        return FrankaRobot(url.host, description=description, realtime=url.options.get("realtime", False))
    from torch_nnosc.hardware.simulated import SimulatedRobot

    return SimulatedRobot(description, realtime=url.options.get("realtime", realtime), **sim_kwargs)
