"""The platform's prediction a plan is made with, from the platform filter's estimate."""

from __future__ import annotations

import numpy as np

from companion.common.frames import Vec3
from companion.estimation.platform_kf import (
    PlatformKalmanFilter,
    PredictionModel,
    predict_constant_turn,
    predict_constant_turn_many,
)
from companion.guidance.config import GuidanceConfig
from companion.mpc import PlatformPrediction


class PlatformPredictor:
    """``predict(kf, now_s)``: the platform's state now and a predictor frozen at this instant (later fixes
    don't change a plan's prediction). The touchdown point is the roof centre raised by the gear height:
    where the vehicle's reference point (what LOCAL_POSITION_NED reports) is when the gear touches the roof.
    Vertically a road vehicle's roof height changes slowly: the filter's vertical acceleration is noise that
    would bend the predicted roof over a 10 s horizon, so it is dropped."""

    def __init__(self, config: GuidanceConfig) -> None:
        self.config = config
        self._cache: tuple[object, float, PlatformPrediction] | None = None

    def predict(self, kf: PlatformKalmanFilter, now_s: float) -> PlatformPrediction | None:
        est = kf.predict(now_s)
        if not est.valid:
            return None
        cached = self._cache
        if cached is not None and cached[0] is est and cached[1] == now_s:
            return cached[2]       # the filter returned its cached estimate: the same prediction
        p = (est.position_m[0], est.position_m[1], est.position_m[2] + self.config.gear_height_m)
        v = est.velocity_m_s
        a = (est.acceleration_m_s2[0], est.acceleration_m_s2[1], 0.0)
        if self.config.prediction_model is PredictionModel.CONSTANT_TURN:
            kc = self.config.platform_kf

            def predictor(t_s: float) -> tuple[Vec3, Vec3]:
                return predict_constant_turn(p, v, a, max(0.0, t_s - now_s),
                                             min_speed_m_s=kc.min_turn_speed_m_s,
                                             max_turn_rate_rad_s=kc.max_turn_rate_rad_s)

            def predictor_many(times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                return predict_constant_turn_many(p, v, a, times_s - now_s,
                                                  min_speed_m_s=kc.min_turn_speed_m_s,
                                                  max_turn_rate_rad_s=kc.max_turn_rate_rad_s)
            pred = PlatformPrediction(now_s, np.asarray(p, dtype=float), np.asarray(v, dtype=float),
                                      np.asarray(a, dtype=float), roof_height_m=p[2], predictor=predictor,
                                      predictor_many=predictor_many)
        else:
            pred = PlatformPrediction(now_s, np.asarray(p, dtype=float), np.asarray(v, dtype=float),
                                      np.asarray(a, dtype=float), roof_height_m=p[2])
        self._cache = (est, now_s, pred)
        return pred
