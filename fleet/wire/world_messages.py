"""The world's messages: central and the world process, over the world keys (DESIGN §7, §8).

The world process (:mod:`simworld.process`) and central's :mod:`central.physical.zenoh_world`
speak the same kind of msgpack maps as the fleet, declared with the same field specs
(:mod:`fleet.wire.specs`) and read by the same :func:`fleet.wire.codec.decode`, with the
``v``/``t``/``q`` header (no sender) and their own size limits: a camera frame is far larger
than a fleet message. Frames carry raw RGB bytes and their shape. In ``decode``, ``agents`` is
the number of robots every robot index must be below and ``shape`` a frame's ``(H, W)``.

Ground truth (the poses in :class:`WorldState` and :class:`Poses`) only feeds statistics and
tests, never a decision.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from fleet.wire.codec import (
    MAX_AGENTS,
    MAX_SEQ,
    MAX_SIDE,
    MAX_TIME_S,
    Context,
    Record,
    Rejected,
    SideWire,
    Spec,
    spec,
)
from fleet.wire.specs import Float, Int, Matrix, OneOf, Raw, Table, Vector

if TYPE_CHECKING:  # numpy is imported only where arrays are made (specs.Table)
    import numpy as np

#: Largest camera frame accepted (a 1280x960 RGB image with its header fits).
MAX_FRAME_BYTES = 4 << 20
#: Largest world control message (step query with wheel commands, poses, info).
MAX_WORLD_BYTES = 64 << 10
#: Largest image side accepted.
MAX_IMAGE_SIDE = 2048
#: Largest dt one step query may ask for, seconds of simulated time.
MAX_STEP_S = 5.0
#: Bound on every wheel speed accepted (rad/s); the world clamps further.
MAX_WHEEL_RAD_S = 1000.0
#: Bound on every position, camera coordinate or length, metres (or degrees for the lens).
MAX_COORD = 1e4
WORLD_OPS = ("step", "render")

_TIME = Float(MAX_TIME_S)


class WheelList(Spec):
    """Wheel commands ``[robot, left_rad_s, right_rad_s]``, read as ``(int, float, float)``: a
    robot of the world, speeds within :data:`MAX_WHEEL_RAD_S`, at most a few per robot."""

    _rows = Matrix(3, MAX_WHEEL_RAD_S)

    def wire(self, value: Any) -> Any:
        return [[int(k), float(left), float(right)] for k, left, right in value]

    def read(self, value: Any, name: str, ctx: Context) -> list[tuple[int, float, float]]:
        rows = self._rows.read(value, name, ctx)
        n = ctx.agents
        if len(rows) > 4 * max(1, n) + 64:  # repeats are legal, floods are not
            raise Rejected("too_large", "too many wheel commands")
        out: list[tuple[int, float, float]] = []
        for k, left, right in rows:
            if k != int(k) or not 0 <= int(k) < n:
                raise Rejected("out_of_range", f"robot {k} not in 0..{n - 1}")
            out.append((int(k), left, right))
        return out


class Robots(Spec):
    """Robot indices of the world, no more of them than robots, as a tuple; any fault is
    ``out_of_range`` (as the world has always counted it)."""

    def wire(self, value: Any) -> Any:
        return [int(k) for k in value]

    def read(self, value: Any, name: str, ctx: Context) -> tuple[int, ...]:
        n = ctx.agents
        if (not isinstance(value, list) or len(value) > n
                or any(type(k) is not int or not 0 <= k < n for k in value)):
            raise Rejected("out_of_range", f"{name!r} is not a list of robots: {value!r:.40}")
        return tuple(value)


class ImageShape(Spec):
    """``[H, W, 3]``, each side ``16 .. MAX_IMAGE_SIDE``; ``(H, W)`` equal to the receiver's
    ``shape`` when it gives one (``out_of_range``)."""

    def wire(self, value: Any) -> Any:
        return [int(x) for x in value]

    def read(self, value: Any, name: str, ctx: Context) -> tuple[int, int, int]:
        if (not isinstance(value, list) or len(value) != 3
                or any(type(x) is not int for x in value) or value[2] != 3
                or not all(16 <= x <= MAX_IMAGE_SIDE for x in value[:2])):
            raise Rejected("bad_field", f"{name!r} is not [H, W, 3]: {value!r:.40}")
        if ctx.shape is not None and tuple(value[:2]) != tuple(ctx.shape):
            raise Rejected("out_of_range", f"frame {value[:2]} where {list(ctx.shape)} expected")
        return (value[0], value[1], value[2])


@dataclass(frozen=True)
class WorldMessage(SideWire):
    """The header of every world message: its sequence number."""

    MAX_BYTES: ClassVar[int] = MAX_WORLD_BYTES
    seq: int = field(metadata=spec(Int(0, MAX_SEQ), key="q"))


_PIXELS = Table("u1")


@dataclass(frozen=True, eq=False)
class Frame(WorldMessage):
    """world -> anyone: a camera frame ``image`` (``(H, W, 3)`` uint8) at sim time ``t_s``."""

    TAG: ClassVar[str] = "frame"
    MAX_BYTES: ClassVar[int] = MAX_FRAME_BYTES
    t_s: float = field(metadata=spec(_TIME, key="time"))
    shape: tuple[int, int, int] = field(init=False, metadata=spec(ImageShape()))
    """``(H, W, 3)``, from the image."""
    image: np.ndarray = field(metadata=spec(_PIXELS, key="rgb"))

    def __post_init__(self) -> None:
        h, w, c = self.image.shape
        object.__setattr__(self, "shape", (int(h), int(w), int(c)))

    @classmethod
    def finish(cls, got: dict[str, Any], ctx: Context) -> None:
        got["image"] = _PIXELS.array(got["image"], got["shape"], "rgb")


@dataclass(frozen=True)
class Wheels(WorldMessage):
    """any driver -> world: wheel commands ``(robot, left_rad_s, right_rad_s)``, applied on
    arrival."""

    TAG: ClassVar[str] = "wheels"
    wheels: list[tuple[int, float, float]] = field(metadata=spec(WheelList(), key="w"))


@dataclass(frozen=True)
class WorldStep(WorldMessage):
    """central -> world (lock-step query): apply ``wheels``, then step ``dt_s`` or render."""

    TAG: ClassVar[str] = "wstep"
    op: str = field(metadata=spec(OneOf(WORLD_OPS)))
    dt_s: float = field(metadata=spec(Float(MAX_STEP_S, lo=0.0), key="dt"))
    wheels: list[tuple[int, float, float]] = field(metadata=spec(WheelList(), key="w"))
    lift: tuple[int, ...] = field(default=(), metadata=spec(Robots(), optional=True))
    """Robots to take off the floor first (their agents have finished)."""


@dataclass(frozen=True)
class WorldState(WorldMessage):
    """world -> central: the sim time and ground truth after a step; after a render, the
    encoded :class:`Frame` in ``frame`` (else empty)."""

    TAG: ClassVar[str] = "wstate"
    MAX_BYTES: ClassVar[int] = MAX_FRAME_BYTES + MAX_WORLD_BYTES
    t_s: float = field(metadata=spec(_TIME, key="time"))
    poses: list[list[float]] = field(metadata=spec(Matrix(3, MAX_COORD, per_agent=True)))
    """``[x_m, y_m, yaw_rad]`` of every robot."""
    frame: bytes = field(default=b"", metadata=spec(Raw()))


@dataclass(frozen=True)
class Poses(WorldMessage):
    """world -> tests, benchmarks (debug key): ground-truth poses ``[x_m, y_m, yaw_rad]``, any
    number of rows."""

    TAG: ClassVar[str] = "poses"
    t_s: float = field(metadata=spec(_TIME, key="time"))
    poses: list[list[float]] = field(metadata=spec(Matrix(3, MAX_COORD)))


_COORDS = Vector(3, MAX_COORD)
_LENGTH = Float(MAX_COORD)
_SIDE_PX = Int(16, MAX_IMAGE_SIDE)


@dataclass(frozen=True)
class CameraWire:
    """The camera in :class:`WorldInfo`: the fields of :class:`fleet.core.geometry.CameraInfo`,
    in its order."""

    eye_m: tuple[float, float, float] = field(metadata=spec(_COORDS))
    target_m: tuple[float, float, float] = field(metadata=spec(_COORDS))
    up: tuple[float, float, float] = field(metadata=spec(_COORDS))
    fov_y_deg: float = field(metadata=spec(_LENGTH))
    width_px: int = field(metadata=spec(_SIDE_PX))
    height_px: int = field(metadata=spec(_SIDE_PX))
    near_m: float = field(metadata=spec(_LENGTH))
    far_m: float = field(metadata=spec(_LENGTH))


@dataclass(frozen=True)
class WorldInfo(WorldMessage):
    """world -> central (``world/info`` query): robots, grid, cell size, camera rate, physics
    step, sim time, the camera and the fiducials' ground positions ``[x_m, y_m]``."""

    TAG: ClassVar[str] = "winfo"
    n_robots: int = field(metadata=spec(Int(1, MAX_AGENTS)))
    rows: int = field(metadata=spec(Int(1, MAX_SIDE)))
    cols: int = field(metadata=spec(Int(1, MAX_SIDE)))
    cell_size_m: float = field(metadata=spec(Float(100.0, gt=0.0)))
    camera_hz: float = field(metadata=spec(Float(1000.0, gt=0.0)))
    physics_dt_s: float = field(metadata=spec(Float(1.0, gt=0.0)))
    t_s: float = field(metadata=spec(_TIME, key="time"))
    camera: CameraWire = field(metadata=spec(Record(CameraWire)))
    fiducials: list[list[float]] = field(metadata=spec(Matrix(2, MAX_COORD)))


__all__ = [
    "MAX_COORD", "MAX_FRAME_BYTES", "MAX_IMAGE_SIDE", "MAX_STEP_S", "MAX_WHEEL_RAD_S",
    "MAX_WORLD_BYTES", "WORLD_OPS", "CameraWire", "Frame", "ImageShape", "Poses", "Robots",
    "WheelList", "Wheels", "WorldInfo", "WorldMessage", "WorldState", "WorldStep",
]
