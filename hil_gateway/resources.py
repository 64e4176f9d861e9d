"""Where the shipped data files live (DBC files, robot parameters, scenarios, default configs)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

_PKG_DIR = Path(__file__).resolve().parent


def data_path(*parts: str) -> Path:
    """Path of a file shipped in ``hil_gateway/data`` (robot.toml, scenarios/, gateway.toml, ...)."""
    return _PKG_DIR.joinpath("data", *parts)


def _shipped_folder(name: str, env_var: str) -> Path:
    """``$env_var``; else the checkout's top-level ``name/``; else ``<prefix>/share/hil-gateway/name``."""
    env = os.environ.get(env_var)
    if env:
        return Path(env)
    checkout = _PKG_DIR.parent / name
    if checkout.is_dir():
        return checkout
    return Path(sys.prefix) / "share" / "hil-gateway" / name


def dbc_dir() -> Path:
    """Folder holding the DBC files: ``$HIL_GATEWAY_DBC_DIR``, the checkout's ``dbc/``, or the installed copy
    in ``<prefix>/share/hil-gateway/dbc``."""
    return _shipped_folder("dbc", "HIL_GATEWAY_DBC_DIR")


def eds_dir() -> Path:
    """Folder holding the EDS files (CiA 306) of the drive and cylinder nodes: ``$HIL_GATEWAY_EDS_DIR``, the
    checkout's ``eds/``, or the installed copy in ``<prefix>/share/hil-gateway/eds``."""
    return _shipped_folder("eds", "HIL_GATEWAY_EDS_DIR")
