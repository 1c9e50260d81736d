"""dynafleet: multi-robot Dyna learning and planning (DESIGN §1, §10).

The package's own modules are the applications (``dynafleet`` commands, the runner, the
experiment, plots, the live view, seed2's mode); below them are the layers they build on:
:mod:`fleet.core` (the pure core), :mod:`fleet.wire` (messages, keys, file formats, zenoh
helpers) and :mod:`fleet.agent` (the agent process). This package file imports nothing.
"""
