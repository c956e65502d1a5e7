"""NumPy float64 evaluator with the interface of the Taichi one, built on the twins.

It is slow (the exact rectangle test loops in Python) and meant for differential
tests and small problems; every number it returns follows docs/model.md literally.
"""

from __future__ import annotations

import numpy as np

from ..model.costs import I_G, I_THETA, N_COSTS
from ..evaluation.base import EvaluatorBase, PathEvaluation, PrimitiveBatch
from ..model.geometry import to_world
from ..kernels.layout import R_OK, R_SKIPPED
from . import physics as ph


class NumpyEvaluator(EvaluatorBase):
    """Reference evaluator (float64).  Same constructor and methods as
    :class:`adp_ti.evaluation.taichi_evaluator.Evaluator`."""

    def _check(self, x, y, yaw):
        return ph.check_poses(
            self.terrain, self.vehicle, self.cost_params, self.underbody, x, y, yaw
        )

    def evaluate(self, poses, gear=None, steer=None, pitch=None, roll=None, reverse=None,
                 skip=None) -> PrimitiveBatch:
        p, pg, ps, pp, pr = self._parents(poses, gear, steer, pitch, roll)
        back = (np.zeros(p.shape[0], dtype=bool) if reverse is None
                else np.broadcast_to(np.asarray(reverse, dtype=bool), (p.shape[0],)))[:, None]
        B, P = p.shape[0], self.n_primitives
        d = self.primitives.gear[None, :].astype(np.float64)
        delta = self.primitives.steer_rad[None, :]
        x = np.repeat(p[:, 0:1], P, axis=1)
        y = np.repeat(p[:, 1:2], P, axis=1)
        yaw = np.repeat(p[:, 2:3], P, axis=1)
        prev_pitch = np.repeat(pp[:, None], P, axis=1)
        prev_roll = np.repeat(pr[:, None], P, axis=1)
        reason = np.zeros((B, P), dtype=np.int8)
        fail = np.zeros((B, P), dtype=np.int16)
        terms = np.zeros((B, P, N_COSTS))
        clear = np.full((B, P), np.inf)
        for s in range(1, self.n_sub + 1):
            fx, fy, fyaw = ph.step_pose(x, y, yaw, d, delta, self.step_m, self.vehicle.wheelbase_m)
            if back.any():
                bx, by, byaw = ph.step_pose_back(x, y, yaw, d, delta, self.step_m, self.vehicle.wheelbase_m)
                fx, fy, fyaw = np.where(back, bx, fx), np.where(back, by, fy), np.where(back, byaw, fyaw)
            x, y, yaw = fx, fy, fyaw
            chk = self._check(x, y, yaw)
            alive = reason == R_OK
            newly = alive & (chk.reason != R_OK)
            reason[newly] = chk.reason[newly]
            fail[newly] = s
            still = alive & ~newly
            t = ph.step_terms(chk, self.step_m, delta, prev_pitch, prev_roll, self.cost_params)
            terms[still] += t[still]
            clear[still] = np.minimum(clear[still], chk.clearance_m[still])
            prev_pitch, prev_roll = chk.pitch_rad, chk.roll_rad
        valid = reason == R_OK
        terms[..., I_G] = np.where((pg[:, None] != 0) & (d != pg[:, None]), 1.0, 0.0)
        terms[..., I_THETA] = np.abs(delta - ps[:, None])
        if skip is not None:  # masked pairs: not evaluated
            bits = np.asarray(skip, dtype=np.int64).reshape(-1, 1)
            masked = ((bits >> np.arange(P)[None, :]) & 1) == 1
            reason[masked] = R_SKIPPED
            fail[masked] = 0
            valid = reason == R_OK
            x, y, yaw = np.where(masked, p[:, 0:1], x), np.where(masked, p[:, 1:2], y), np.where(masked, p[:, 2:3], yaw)
        terms[~valid] = 0.0
        return PrimitiveBatch(
            end_poses=np.stack([x, y, yaw], axis=-1),
            valid=valid,
            reason=reason,
            fail_step=fail,
            end_pitch=np.where(valid, prev_pitch, 0.0),
            end_roll=np.where(valid, prev_roll, 0.0),
            min_clearance=np.where(valid, clear, 0.0),
            terms=terms,
        )

    def evaluate_packed(self, parents_local: np.ndarray) -> np.ndarray:
        """The packed interface of the Taichi evaluator (map-local in, packed out)."""
        from ..kernels import layout as lay

        pl = np.asarray(parents_local, dtype=np.float64)
        world = to_world(pl[:, 0:3], self.terrain.origin_m)
        r = self.evaluate(world, pl[:, lay.PI_GEAR], pl[:, lay.PI_STEER], pl[:, lay.PI_PITCH],
                          pl[:, lay.PI_ROLL], pl[:, lay.PI_DIR] != 0, pl[:, lay.PI_SKIP])
        out = np.zeros(r.valid.shape + (lay.PRIM_OUT,), dtype=np.float64)
        out[..., 0:3] = self.to_local(r.end_poses)
        out[..., lay.PO_REASON] = r.reason
        out[..., lay.PO_FAIL_STEP] = r.fail_step
        out[..., lay.PO_PITCH] = r.end_pitch
        out[..., lay.PO_ROLL] = r.end_roll
        out[..., lay.PO_CLEAR] = r.min_clearance
        out[..., lay.PO_TERMS:lay.PO_TERMS + N_COSTS] = r.terms
        return out

    def soft_walls(self, rows, cols, n_headings: int = 24) -> np.ndarray:
        """Float64 twin of :meth:`adp_ti.evaluation.taichi_evaluator.Evaluator.soft_walls`: heading by
        heading (-pi + 2 pi k / n), the cells with no valid heading yet are checked with
        the path evaluator's per-pose checks; bool of the shape of ``rows``."""
        from ..evaluation.softwalls import check_cells, check_headings, heading_table

        n = check_headings(n_headings)
        r, c = check_cells(self.terrain.shape, rows, cols)
        xs, ys = self.terrain.cell_centres()
        cx, cy = xs[c.ravel()], ys[r.ravel()]
        wall = np.ones(r.size, dtype=bool)
        for dx, dy, yaw in heading_table(n, self.vehicle.wheelbase_m):
            todo = np.flatnonzero(wall)
            if todo.size == 0:
                break
            chk = self._check(cx[todo] + dx, cy[todo] + dy, np.full(todo.size, yaw))
            wall[todo[chk.reason == R_OK]] = False
        return wall.reshape(r.shape)

    def evaluate_path(self, poses, gear=None, steer=None) -> PathEvaluation:
        p, g, s, ds = self._path(poses, gear, steer)
        chk = self._check(p[:, 0], p[:, 1], p[:, 2])
        M = p.shape[0]
        prev_pitch = np.concatenate([chk.pitch_rad[:1], chk.pitch_rad[:-1]])
        prev_roll = np.concatenate([chk.roll_rad[:1], chk.roll_rad[:-1]])
        terms = ph.step_terms(chk, ds, s, prev_pitch, prev_roll, self.cost_params)
        if M > 1:
            terms[1:, I_G] = ((g[1:] != g[:-1]) & (g[1:] != 0) & (g[:-1] != 0)).astype(float)
            terms[1:, I_THETA] = np.abs(s[1:] - s[:-1])
        terms[0] = 0.0
        return PathEvaluation(
            poses=p,
            gear=g,
            steer_rad=s,
            ds_m=ds,
            reason=chk.reason.astype(np.int8),
            z_m=chk.z_m,
            pitch_rad=chk.pitch_rad,
            roll_rad=chk.roll_rad,
            forces_n=chk.forces_n,
            clearance_m=chk.clearance_m,
            obstacle_dist_m=chk.obstacle_dist_m,
            terms=terms,
        )
