"""Recordings shipped with the package: real pedestrian walks to replay as the person.

``RECORDINGS`` names the ETH/UCY scenes in ``data/ethucy/`` (see its README for the source, the
citation and the terms). ``gym.make("SideBySideReplay-v0", recording="biwi_hotel")`` replays one;
:func:`recording_path` gives the file for other tools.
"""

from __future__ import annotations

from pathlib import Path

from accompany_gym.config_base import ConfigError

DATA_DIR = Path(__file__).resolve().parent

#: name -> (file inside the package, scene)
RECORDINGS: dict[str, tuple[str, str]] = {
    "biwi_eth": ("ethucy/biwi_eth.txt", "ETH university entrance"),
    "biwi_hotel": ("ethucy/biwi_hotel.txt", "ETH hotel street"),
    "crowds_zara01": ("ethucy/crowds_zara01.txt", "UCY Zara shop front 1"),
    "crowds_zara02": ("ethucy/crowds_zara02.txt", "UCY Zara shop front 2"),
    "students003": ("ethucy/students003.txt", "UCY university"),
}


def recording_path(name: str) -> Path:
    """The file of the shipped recording ``name`` (one of :data:`RECORDINGS`)."""
    if name not in RECORDINGS:
        raise ConfigError(
            f"unknown recording {name!r}; the package ships {', '.join(RECORDINGS)} "
            "(or give your own file with path=FILE)"
        )
    path = DATA_DIR / RECORDINGS[name][0]
    if not path.is_file():  # a broken install, not a user error
        raise FileNotFoundError(
            f"recording {name!r} should be at {path} but is missing; reinstall accompany-gym"
        )
    return path


__all__ = ["DATA_DIR", "RECORDINGS", "recording_path"]
