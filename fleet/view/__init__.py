"""The live view: a read-only web page of a running fleet (DESIGN §9).

- :mod:`fleet.view.state`: :class:`ViewState`, the latest snapshot (its schema) and its JSON;
- :mod:`fleet.view.server`: :class:`ViewServer`, the HTTP server of the page, ``/state``,
  ``/events`` and ``/camera.jpg``; :func:`parse_address`, :class:`ViewError`;
- :mod:`fleet.view.sources`: what fills the state, :class:`SimSource` (the in-process
  simulator) and :class:`ZenohSource` (a distributed fleet);
- :mod:`fleet.view.live`: :class:`LiveView` (server and zenoh source, what ``--view`` starts)
  and :func:`jpeg_from_rgb`;
- :mod:`fleet.view.demo`: the in-process demo, ``python -m fleet.view``.

The public names are importable from here (``from fleet.view import LiveView``). They are
loaded on first use, so importing one part does not load the others, and
``python -m fleet.view.live`` runs without the package having imported that module first.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fleet.view.live import LiveView, jpeg_from_rgb
    from fleet.view.server import ViewError, ViewServer, parse_address
    from fleet.view.sources import SimSource, SimStopped, ZenohSource
    from fleet.view.state import ViewState

#: public name -> the module that defines it
_HOMES = {
    "LiveView": "fleet.view.live", "jpeg_from_rgb": "fleet.view.live",
    "ViewError": "fleet.view.server", "ViewServer": "fleet.view.server",
    "parse_address": "fleet.view.server",
    "SimSource": "fleet.view.sources", "SimStopped": "fleet.view.sources",
    "ZenohSource": "fleet.view.sources",
    "ViewState": "fleet.view.state",
}

__all__ = ["LiveView", "SimSource", "SimStopped", "ViewError", "ViewServer", "ViewState",
           "ZenohSource", "jpeg_from_rgb", "parse_address"]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value  # the next lookup is an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
