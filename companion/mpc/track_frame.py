"""The platform's track frame: the planner's frame turned about the up axis so that the first horizontal
axis points along the platform's velocity (the second across it). The one home of that rotation.

Why a second frame: the QP bounds the vehicle's speed per horizontal axis (the axes are separate QPs), a
box around the speed disc whose corners are sqrt(2) times the top speed. Near the top speed the plans that
cost least sit in those corners and are refused as too fast at every T (a platform at 27 m/s on a diagonal
road, a vehicle with 35 m/s). In the track frame a box *inside* the disc (``inscribed_speed_box``) splits the
top speed between along and across the road, as the rendezvous needs it: every plan of that QP is within
the top speed. The acceleration and jerk boxes there are eq. 14's, turned, or the squares inside their discs
(``TrackFrame.box_scale``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.mpc.config import MpcConfig
from companion.mpc.time_optimal import TimeOptimalError, time_optimal_bound
from companion.mpc.types import FloatArray, Plan, PlatformPrediction, VehicleKinematics

# the splits of the speed disc tried: the cross-track limit as a share of the top speed (along: the rest)
CROSS_SHARES = (0.1, 0.15, 0.2, 0.3, 0.45, 0.6, 0.75)
BOX_SCALE = math.sqrt(0.5)   # the track frame's horizontal acceleration and jerk boxes (TrackFrame.box_scale)
_TRACK_SAMPLES = 9           # predicted velocities the track direction is the mean of


def track_rotation(velocity_m_s: FloatArray, up_axis: int) -> FloatArray:
    """``R`` (3, 3) with ``x_track = R x``: the horizontal axes turned so that the first (of the two
    non-up axes, in order) is along the horizontal part of ``velocity_m_s``; the identity below 1 mm/s."""
    h0, h1 = (ax for ax in range(3) if ax != up_axis)
    rot = np.eye(3)
    speed = math.hypot(float(velocity_m_s[h0]), float(velocity_m_s[h1]))
    if speed > 1e-3:
        c, s = float(velocity_m_s[h0]) / speed, float(velocity_m_s[h1]) / speed
        rot[h0, h0], rot[h0, h1], rot[h1, h0], rot[h1, h1] = c, s, -s, c
    return rot


@dataclass(frozen=True)
class TrackFrame:
    """A rotation into the track frame and the speed box the QP uses there.

    Attributes
    ----------
    rotation : ndarray (3, 3)
        Planner frame to track frame, ``x_track = rotation @ x``.
    speed_limits_m_s : tuple of 3 floats
        The vehicle's absolute speed limit per track axis (the up axis: inf), m/s; the horizontal pair
        satisfies ``along^2 + across^2 <= top speed^2``.
    box_scale : float
        The factor on the horizontal acceleration and jerk limits in this frame. ``BOX_SCALE``, 1/sqrt 2:
        the squares inscribed in the limits' discs, the plan's horizontal acceleration (jerk) of norm
        within ``a_max`` (``j_max``); eq. 14's per-axis box, turned, lets a straight chase that needs a
        cross-track correction fly in its corners, tilted by ``atan(sqrt 2 a_max / g)`` (36 deg at
        5 m/s^2). 1 (``full_box()``): that box (``LandingPlanner``'s fallback search; a chase near the top
        speed needs the whole along-track acceleration).
    """

    rotation: FloatArray
    speed_limits_m_s: tuple[float, float, float]
    box_scale: float = BOX_SCALE

    def full_box(self) -> TrackFrame:
        """This frame with eq. 14's per-axis boxes turned (``box_scale`` 1)."""
        return TrackFrame(self.rotation, self.speed_limits_m_s, 1.0)

    def vehicle(self, vehicle: VehicleKinematics) -> VehicleKinematics:
        """The vehicle's state in the track frame."""
        r = self.rotation
        return VehicleKinematics(r @ vehicle.position_m, r @ vehicle.velocity_m_s,
                                 r @ vehicle.acceleration_m_s2)

    def platform(self, platform: PlatformPrediction) -> PlatformPrediction:
        """The platform's estimate and prediction in the track frame."""
        r = self.rotation

        def many(times_s: FloatArray) -> tuple[FloatArray, FloatArray]:
            p, v = platform.predict_many(times_s)
            return p @ r.T, v @ r.T

        return PlatformPrediction(platform.t_s, r @ platform.position_m, r @ platform.velocity_m_s,
                                  r @ platform.acceleration_m_s2, platform.roof_height_m,
                                  predictor_many=many)

    def plan_back(self, plan: Plan) -> Plan:
        """A track-frame plan in the planner's frame (row vectors: ``x = x_track @ R``)."""
        r = self.rotation
        return Plan.trusted(plan.t0_s, plan.h_s, plan.position_m @ r, plan.velocity_m_s @ r,
                            plan.acceleration_m_s2 @ r, plan.jerk_m_s3 @ r, plan.mode)


def inscribed_speed_box(vehicle: VehicleKinematics, platform: PlatformPrediction, t_s: float, t_go_s: float,
                        config: MpcConfig) -> TrackFrame:
    """The track frame of the next ``t_go_s`` and a speed box inside the top-speed disc for that touchdown.

    The track is the mean direction of the platform's predicted velocity over ``[t_s, t_s + t_go_s]`` (a
    predicted turn bends it; the chord keeps the cross-track part small both sides). The split of the disc
    between the two axes is the one of ``CROSS_SHARES`` whose box gives the earliest jerk-limited touchdown
    (``time_optimal_bound`` with that box: a rendezvous far across a fast road needs most of the speed along
    it, one beside a slow platform the other way round), among the splits whose cross-track limit holds the
    platform's largest predicted cross-track speed and the vehicle's own now (the QP is infeasible at once
    below either); none holds them: the widest.
    """
    up = config.up_axis
    top = config.max_speed_m_s
    times = t_s + np.linspace(0.0, max(float(t_go_s), 0.0), _TRACK_SAMPLES)
    pps, vps = platform.predict_many(times)
    rot = track_rotation(vps.mean(axis=0), up)
    h0, h1 = (ax for ax in range(3) if ax != up)
    vp_track, v_track = rot @ vps[0], rot @ vehicle.velocity_m_s
    rel_p = rot @ (vehicle.position_m - pps[0])
    rel_v = v_track - vp_track
    rel_a = np.clip(rot @ vehicle.acceleration_m_s2, -config.a_max_m_s2, config.a_max_m_s2) - \
        rot @ platform.acceleration_m_s2
    need = max(float(np.abs(vps @ rot[h1]).max()), abs(float(v_track[h1])))
    v_target = np.zeros(3)
    v_target[up] = -config.touchdown_vertical_speed_m_s
    best: tuple[float, float] | None = None
    shares = [x for x in CROSS_SHARES if x * top > need] or [CROSS_SHARES[-1]]
    for share in shares:
        cross = share * top
        along = math.sqrt(top * top - cross * cross)
        lo, hi = np.full(3, -1.0e4), np.full(3, 1.0e4)
        lo[h0], hi[h0] = -along - vp_track[h0], along - vp_track[h0]
        lo[h1], hi[h1] = -cross - vp_track[h1], cross - vp_track[h1]
        try:
            t_star = time_optimal_bound(rel_p, rel_v, rel_a, config.a_max_m_s2, config.j_max_m_s3, v_target,
                                        (lo, hi))
        except TimeOptimalError:
            continue
        if best is None or t_star < best[0]:
            best = (t_star, share)
    share = best[1] if best is not None else shares[-1]
    limits = [math.inf, math.inf, math.inf]
    limits[h0], limits[h1] = top * math.sqrt(1.0 - share * share), top * share
    return TrackFrame(rot, (limits[0], limits[1], limits[2]))


__all__ = ["BOX_SCALE", "CROSS_SHARES", "TrackFrame", "inscribed_speed_box", "track_rotation"]
