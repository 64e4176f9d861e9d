"""Where the shipped data files live (DBC files, robot parameters, scenarios, default configs)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

_PKG_DIR = Path(__file__).resolve().parent


def data_path(*parts: str) -> Path:
    """Path of a file shipped in ``hil_gateway/data`` (robot.toml, scenarios/, gateway.toml, ...)."""
    return _PKG_DIR.joinpath("data", *parts)


def dbc_dir() -> Path:
    """Folder holding the DBC files.

    Order: ``$HIL_GATEWAY_DBC_DIR``; the source checkout's top-level ``dbc/``; the installed copy in
    ``<prefix>/share/hil-gateway/dbc``.
    """
    env = os.environ.get("HIL_GATEWAY_DBC_DIR")
    if env:
        return Path(env)
    checkout = _PKG_DIR.parent / "dbc"
    if checkout.is_dir():
        return checkout
    return Path(sys.prefix) / "share" / "hil-gateway" / "dbc"


def eds_dir() -> Path:
    """Folder holding the EDS files (CiA 306) of the drive and cylinder nodes.

    Order: ``$HIL_GATEWAY_EDS_DIR``; the source checkout's top-level ``eds/``; the installed copy in
    ``<prefix>/share/hil-gateway/eds``.
    """
    env = os.environ.get("HIL_GATEWAY_EDS_DIR")
    if env:
        return Path(env)
    checkout = _PKG_DIR.parent / "eds"
    if checkout.is_dir():
        return checkout
    return Path(sys.prefix) / "share" / "hil-gateway" / "eds"
