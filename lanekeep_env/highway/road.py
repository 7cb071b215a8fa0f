"""The paper's road in highway-env: circular arcs joined without transitions.

A :class:`CurvatureRoad` is a chain of highway-env ``StraightLane`` / ``CircularLane``
segments in a ``RoadNetwork`` (nodes ``"n0" -> "n1" -> ...``), tangent-continuous, whose
curvature is piecewise constant: the curvature steps of a LaneKeep-v0 episode placed along
the road at the arc length the car's CG has covered when the linear env switches
``rho_ref``, ``s_k = sum_{j<k} v_j dt`` (``v_j`` the speed held over step ``j``,
:meth:`lanekeep_env.scenarios.Episode.speed`). The road starts ``lead_in`` metres behind
the CG's start (straight) and ends ``lead_out`` metres past the distance the episode can
cover; arcs are split into lanes of at most a quarter turn (``CircularLane`` resolves its
phase within +-pi of its start).

Curvature sign: ``rho > 0`` a left bend (highway-env ``clockwise=True``, counter-clockwise
in the right-handed frame, see :mod:`lanekeep_env.highway.vehicle`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork

__all__ = ["CurvatureRoad", "LanePoint"]

_LINES = (LineType.CONTINUOUS, LineType.CONTINUOUS)
_MAX_PHASE = math.pi / 2  # [rad] per CircularLane


class LanePoint:
    """A world point in lane coordinates: segment index, arc length ``s`` along the road
    [m], lateral offset ``lateral`` [m] (positive left), lane heading there [rad], curvature
    of the segment [1/m]."""

    __slots__ = ("curvature", "heading", "index", "lateral", "s")

    def __init__(self, index: int, s: float, lateral: float, heading: float, curvature: float):
        self.index, self.s, self.lateral = index, s, lateral
        self.heading, self.curvature = heading, curvature


class CurvatureRoad:
    """Piecewise-constant curvature road of highway-env lanes.

    Parameters
    ----------
    events : sequence of (s [m], rho [1/m])
        Curvature ``rho`` from arc length ``s`` on (increasing ``s``, ``s > 0``); the
        curvature is 0 before the first event.
    length : float
        Arc length the car may cover from ``s = 0`` [m].
    lead_in, lead_out : float
        Straight road behind ``s = 0`` and road past ``length`` [m].
    width : float
        Lane width [m] (drawing only).
    """

    def __init__(
        self,
        events: Sequence[tuple[float, float]],
        length: float,
        *,
        lead_in: float = 50.0,
        lead_out: float = 100.0,
        width: float = 3.7,
    ) -> None:
        pieces: list[tuple[float, float]] = [(-lead_in, 0.0)]  # (start s, curvature)
        for s, rho in events:
            s, rho = float(s), float(rho)
            if not s > pieces[-1][0]:
                raise ValueError(f"events: arc lengths must increase and be > 0, got {events}")
            pieces.append((s, rho))
        end = max(float(length), pieces[-1][0]) + lead_out
        self.network = RoadNetwork()
        self.lanes: list = []
        self.starts: list[float] = []
        self.curvatures: list[float] = []
        pos, heading = np.array([-lead_in, 0.0]), 0.0
        for j, (s0, rho) in enumerate(pieces):
            s1 = pieces[j + 1][0] if j + 1 < len(pieces) else end
            n_sub = 1 if rho == 0.0 else max(1, math.ceil(abs(rho) * (s1 - s0) / _MAX_PHASE))
            for m in range(n_sub):
                a = s0 + (s1 - s0) * m / n_sub
                b = s0 + (s1 - s0) * (m + 1) / n_sub
                lane = self._segment(pos, heading, rho, b - a, width)
                name = len(self.lanes)
                self.network.add_lane(f"n{name}", f"n{name + 1}", lane)
                self.lanes.append(lane)
                self.starts.append(a)
                self.curvatures.append(rho)
                pos, heading = lane.position(lane.length, 0.0), lane.heading_at(lane.length)
        self.end = end
        self.lead_in = float(lead_in)

    @staticmethod
    def _segment(pos: np.ndarray, heading: float, rho: float, length: float, width: float):
        if rho == 0.0:
            d = np.array([math.cos(heading), math.sin(heading)])
            return StraightLane(pos, pos + length * d, width=width, line_types=_LINES)
        R = 1.0 / abs(rho)
        left = rho > 0.0
        phase = heading - math.pi / 2 if left else heading + math.pi / 2
        center = pos - R * np.array([math.cos(phase), math.sin(phase)])
        sweep = length / R
        return CircularLane(
            center,
            R,
            phase,
            phase + sweep if left else phase - sweep,
            clockwise=left,
            width=width,
            line_types=_LINES,
        )

    def position(self, s: float, lateral: float = 0.0) -> np.ndarray:
        """World position of the lane point (``s`` [m], ``lateral`` [m])."""
        j = self._index_of(s)
        return self.lanes[j].position(s - self.starts[j], lateral)

    def heading(self, s: float) -> float:
        """Lane heading at arc length ``s`` [rad]."""
        j = self._index_of(s)
        return float(self.lanes[j].heading_at(s - self.starts[j]))

    def _index_of(self, s: float) -> int:
        j = int(np.searchsorted(self.starts, s, side="right")) - 1
        return min(max(j, 0), len(self.lanes) - 1)

    def locate(self, position: np.ndarray, hint: int = 0) -> LanePoint:
        """The lane coordinates of a world point, searching the segments from ``hint``.

        The segment is the one whose longitudinal range contains the point (the first or
        last segment extrapolate). Raises ``ValueError`` if the point is off the road's ends.
        """
        n = len(self.lanes)
        j = min(max(int(hint), 0), n - 1)
        came = 0  # direction of the last move: a reversal means a junction, stay there
        for _ in range(n + 1):
            lane = self.lanes[j]
            lon, lat = lane.local_coordinates(position)
            if lon < 0.0 and j > 0 and came != 1:
                j, came = j - 1, -1
                continue
            if lon >= lane.length and j < n - 1 and came != -1:
                j, came = j + 1, 1
                continue
            s = self.starts[j] + float(lon)
            if not -self.lead_in <= s <= self.end:
                raise ValueError(
                    f"position {np.asarray(position).tolist()} is off the road (s = {s:.1f} m, "
                    f"road from {-self.lead_in} to {self.end:.1f} m)"
                )
            return LanePoint(j, s, float(lat), float(lane.heading_at(lon)), self.curvatures[j])
        raise RuntimeError("locate: no segment found")  # pragma: no cover
