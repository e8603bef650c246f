"""Per-arm optimisation IK, solved for all arms of a cell in one system.

Each arm minimises   w_err * |W e(q)|^2 + w_reg * |q - q_ref|^2 + w_lim * barrier(q)
with e = [p - p*, log3(R*^T R)] (position in the world, rotation in the target frame) by Newton's method with
the Gauss-Newton Hessian and a backtracking line search. Every joint of the cell belongs to one block
(kinematics/blocks.py): an arm's own joints, or, for the arms of a robot on a mobile base, the base's joints and
all of those arms' joints, whose objectives are then summed and minimised together. The cell's Hessian is block
diagonal: one solve of the stacked system is the set of per-block Newton steps, and the line search still
accepts or halves each block's step on its own. Batching this way keeps the count of Python-level calls per
frame small, which is what a frame costs here (not the kinematics).

The free rotation (scenarios B, C) is the x component of the rotation error, i.e. rotation about the handle
bar. It leaves the residual; beyond +-free_bound a one-sided quadratic penalty (weight w_lim, like the joint
limits) holds it, so the grasp cannot slide towards the 180 degree singularity of the log map. Both penalties
are C1 (no kink for the line search to stall on) and have curvature at their edge: a cubic one, tried first,
has none there, and Newton crawled linearly (6-8 iterations) whenever the free angle rested on its bound.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pinocchio as pin

from kinematics import so3_kernels
from kinematics.blocks import Blocks
from kinematics.cell_model import CellModel
from kinematics.tool_frames import ToolFrames

from . import curvature, ik_loop, kernels, manip_gradient

# A Newton decrement below this (cost units: w_err * m^2, i.e. ~1e-9 m of pose) is no progress at all.
DECREMENT_FLOOR = 1e-14


@dataclass(frozen=True)
class IKParams:
    w_err: float
    w_reg: float
    w_lim: float
    max_iterations: int
    residual: float
    limit_margin: float
    free_bound: float  # rad

    @classmethod
    def from_cell(cls, cell: CellModel, **overrides: Any) -> IKParams:
        ik = cell.config.ik
        base = cls(
            w_err=ik.w_err,
            w_reg=ik.w_reg,
            w_lim=ik.w_lim,
            max_iterations=ik.max_iterations,
            residual=ik.residual,
            limit_margin=ik.limit_margin,
            free_bound=float(np.deg2rad(ik.free_angle_bound_deg)),
        )
        return replace(base, **overrides)


@dataclass(eq=False, slots=True)
class FreeAngleTerms:
    """Scenario D's additions to the free-mode objective (planner.py says how D sets them): a spring
    w_phi (phi - phi_ref)^2 per arm on the free angle, and -w_m sum_a log m_a (floored by ``m_floor``).
    Not frozen: D builds one or two a frame, and a frozen dataclass's __init__ (object.__setattr__ a field)
    cost five times a plain one's, a few microseconds of D's step; nothing changes one once built."""

    w_phi: np.ndarray  # (A,)
    phi_ref: np.ndarray  # (A,) rad, from the nominal grasp
    w_m: float = 0.0
    m_floor: float = 0.0
    linear: bool = False  # the term is -w_m sum_a m_a instead of its log (a candidate the ablation measures)
    # log m linearised about q0 with its gradient g0 there, (q0, g0): one gradient a frame instead of one per
    # evaluation, and the same step to first order (the planner passes the last solution's)
    tangent: tuple[np.ndarray, np.ndarray] | None = None


@dataclass
class Evaluation:
    """The kinematics at one configuration: errors and Jacobians of every arm, stacked (6 rows an arm); the
    objective's terms per block."""

    q: np.ndarray  # (nq,)
    err: np.ndarray  # (A, 6) position error [m], rotation error [rad]
    jac: np.ndarray  # (6A, nq) d err / dq
    jac_local: np.ndarray  # (A, 6, nq) frame Jacobians in the tool frame
    logm: np.ndarray | None = None  # (A,) log m, where the objective needs it
    grad_logm: np.ndarray | None = None  # (nq,) of sum_a log m_a
    cost: np.ndarray | None = None  # (B,)
    grad: np.ndarray | None = None  # (nq,)
    hess: np.ndarray | None = None  # (nq, nq)
    rot: np.ndarray | None = None  # (A, 3, 3) the tools' rotations
    jinv: np.ndarray | None = None  # (A, 3, 3) Jr^-1 of each rotation error (so3_kernels.pose_errors)


@dataclass
class IKResult:
    q: np.ndarray
    iterations: np.ndarray  # (A,) its block's
    converged: np.ndarray  # (A,) bool, its block's
    pos_err: np.ndarray  # (A,) m
    rot_err: np.ndarray  # (A,) rad, in the constrained directions
    free_angle: np.ndarray  # (A,) rad
    evaluation: Evaluation
    solve_time_s: float
    cost: np.ndarray  # (B,) the objective at q, per block (per arm on a cell without shared joints)


class CellIK:
    def __init__(
        self, cell: CellModel, params: IKParams | None = None, compiled: bool = True, held_curvature: bool = True
    ):
        """``compiled``: solve with ik_loop's compiled loop wherever it covers the model and the objective (the
        same results to the bit); False: always the Python reference loop (the tests compare the two).
        ``held_curvature``: False leaves the residuals' curvature out of the blocks whose base the heading planner
        drives (scenario D's: see ``_curved``)."""
        self.cell = cell
        self.params = params or IKParams.from_cell(cell)
        self.model = cell.model
        self.frames = [a.tool_frame for a in cell.arms]
        if cell.model.nq != cell.model.nv:
            raise ValueError("the cell's joints must be revolute or prismatic (nq = nv)")
        blocks = Blocks.of_arms([a.q_idx for a in cell.arms], cell.nq)
        self.blocks = blocks
        self.block_of = blocks.of
        self.block_start, self.block_stop = blocks.start, blocks.stop
        self.arm_start, self.arm_stop = blocks.arm_start, blocks.arm_stop
        self.tools = ToolFrames(self.model, self.frames, self.arm_start, self.arm_stop, list(blocks.columns))
        self.A = len(cell.arms)
        margin = self.params.limit_margin
        self.lo, self.hi = cell.lower, cell.upper
        self.lo_m, self.hi_m = self.lo + margin, self.hi - margin
        self._diag = np.arange(cell.nq)
        self._rows_free = np.array([6 * i + k for i in range(self.A) for k in (0, 1, 2, 4, 5)])
        # Mobile bases: regularised towards their last pose (``base_ref``, set by the planner each frame) with
        # their own weight, never towards the rest pose (which would pull every base back to its start).
        self.w_reg = np.full(cell.nq, self.params.w_reg)
        self.base_q = np.array([j for b in cell.bases for j in b.q_idx], dtype=int)
        for b in cell.bases:
            self.w_reg[b.q_idx] *= b.config.weight
        diff = [b for b in cell.bases if b.config.kind == "diff_drive"]  # one a robot, whatever its arms
        self.diff_q = np.array([b.q_idx for b in diff], dtype=np.int64).reshape(-1, 3)
        self.base_ref: np.ndarray | None = None  # (nq,) the last commanded q, whose base entries count
        # Differential-drive bases are driven by the heading planner (heading.py), not solved for: while ``hold``
        # is set (their x, y, yaw, (k, 3)), every solve starts them there and gives them no step.
        self.hold: np.ndarray | None = None
        self._held = np.zeros(cell.nq, dtype=np.bool_)
        self._held[self.diff_q.ravel()] = True
        self._none_held = np.zeros(cell.nq, dtype=np.bool_)
        self._no_terms = FreeAngleTerms(np.zeros(self.A), np.zeros(self.A))
        self._no_logm = np.zeros(self.A)
        self._no_grad = np.zeros(cell.nq)
        self._B = blocks.n
        # Blocks of several arms (a YuMi on a mobile base) take the residuals' own curvature into their Newton
        # model (curvature.py; ``_curv`` holds it for the evaluation at hand), a held base's too (the diff-drive
        # YuMi: its held joints get no step either way). Measured there once it tracked (its right wrists' rest
        # moved, the cell file): Newton iterations a frame on circle A / B / C / D 4.09 / 5.73 / 8.24 / 1.67 ->
        # 2.31 / 2.99 / 4.91 / 1.97, carry B 3.42 -> 2.32, every handle's mean, p99 and max error within 0.02 mm
        # of before on circle, carry and square2m (A-D); joint jerk p99 moved both ways (docs/mobile_bases.md).
        # Left out before, while its arms lost the payload on carry, where they ended up moved with any change to
        # the solve (carry B p99 125 -> 153 mm).
        # Not in D's solves on a held base's block: there the free angle's spring curves the direction B and C left
        # to the regulariser, so each arm's 7 joints leave it one direction (a fixed YuMi arm's, which takes no such
        # term), and the term was work at every evaluation for nothing (yumi_pair_diffdrive D, Newton iterations a
        # frame on circle 1.15 with it, 1.06 without; square2m 1.14 both; every handle's error as before to
        # 1e-4 mm). The omni YuMi's D keeps it (1.001 iterations either way; its results stay as they were).
        self._curved = np.diff(blocks.arm_ptr) > 1
        if not held_curvature:
            held_blocks = np.zeros(blocks.n, dtype=np.bool_)
            held_blocks[blocks.of[self.diff_q.ravel()]] = True
            self._curved &= ~held_blocks
        self._any_curved = bool(self._curved.any())
        self._curv = np.zeros((cell.nq, cell.nq))
        self._coupled = blocks.coupled
        self._tool_args = self.tools.kernel_args() if self.tools.joints is not None else ()
        self.compiled = compiled and self.tools.joints is not None

    def clip(self, q: np.ndarray) -> np.ndarray:
        """q within the joint limits (np.clip's dispatch costs more than the two ufuncs on vectors this small)."""
        return np.minimum(np.maximum(q, self.lo), self.hi)

    def evaluate(
        self, q: np.ndarray, rot_T: np.ndarray, pos_t: np.ndarray, terms: FreeAngleTerms | None = None
    ) -> Evaluation:
        rot, pos, jac_local = self.tools.compute(q)
        A = self.A
        err, jac, jinv = np.empty((A, 6)), np.empty((6 * A, self.model.nv)), np.empty((A, 3, 3))
        so3_kernels.pose_errors(rot, pos, jac_local, rot_T, pos_t, err, jac, jinv)
        ev = Evaluation(q, err, jac, jac_local, rot=rot, jinv=jinv)
        if terms is not None and terms.w_m > 0.0 and terms.tangent is None:
            ev.logm, ev.grad_logm = manip_gradient.log_manipulability(
                jac_local, self.arm_start, self.arm_stop, terms.m_floor
            )
            if terms.linear:
                g = self._linear_m_gradient(jac_local, terms.m_floor, ev.logm, ev.grad_logm)
                ev.logm, ev.grad_logm = np.exp(ev.logm), g
        return ev

    @property
    def held(self) -> np.ndarray:
        """(nq,) bool: the joints the solves give no step (the differential-drive bases, while held)."""
        return self._none_held if self.hold is None else self._held

    def _linear_m_gradient(self, jac_local: np.ndarray, floor: float, logm: np.ndarray, grad: np.ndarray) -> np.ndarray:
        """The gradient of sum_a m_a (the linear candidate of D's term) from log m (A,) and the gradient of its sum:
        each arm's m times its own gradient of log m, which the summed gradient holds apart only when every block
        has one arm."""
        if not self.blocks.coupled:
            return grad * np.exp(logm)[self.block_of]
        out = np.zeros(self.cell.nq)
        for a in range(self.A):
            _, g = manip_gradient.log_manipulability(
                jac_local[a : a + 1], self.arm_start[a : a + 1], self.arm_stop[a : a + 1], floor
            )
            out += np.exp(logm[a]) * g
        return out

    def regularization_target(self, q_ref: np.ndarray) -> np.ndarray:
        """``q_ref`` with every mobile base's entries at its last pose (once the planner has set one)."""
        if self.base_ref is None or not len(self.base_q):
            return q_ref
        out = q_ref.copy()
        out[self.base_q] = self.base_ref[self.base_q]
        return out

    def objective_reference(
        self, ev: Evaluation, q_ref: np.ndarray, free: bool, terms: FreeAngleTerms | None = None
    ) -> None:
        """Cost per block, gradient and Gauss-Newton Hessian in plain numpy: the readable statement of what
        ``kernels.newton_system`` computes (the tests hold the two equal). Not used in the hot loop."""
        p = self.params
        if free:
            # The rotation about the bar drops out of the residual; beyond +-free_bound a penalty pushes it back.
            r = ev.err.ravel()[self._rows_free]
            jac = ev.jac[self._rows_free]
            rows = 5
        else:
            r = ev.err.ravel()
            jac = ev.jac
            rows = 6
        q = ev.q
        dq = q - q_ref
        B, arm_block = self._B, self.blocks.arm_block

        def per_block(per_arm: np.ndarray) -> np.ndarray:
            return np.bincount(arm_block, weights=per_arm, minlength=B).astype(float)

        cost: np.ndarray = per_block(p.w_err * (r * r).reshape(self.A, rows).sum(axis=1)) + np.bincount(
            self.block_of, weights=self.w_reg * dq * dq, minlength=B
        )
        grad = (2 * p.w_err) * (r @ jac) + (2 * self.w_reg) * dq
        H = (2 * p.w_err) * (jac.T @ jac)
        diag = 2 * self.w_reg
        if (q < self.lo_m).any() or (q > self.hi_m).any():
            d_lo = np.maximum(self.lo_m - q, 0.0)
            d_hi = np.maximum(q - self.hi_m, 0.0)
            cost += p.w_lim * np.bincount(self.block_of, weights=d_lo**2 + d_hi**2, minlength=B)
            grad += (2 * p.w_lim) * (d_hi - d_lo)
            diag += (2 * p.w_lim) * ((d_lo > 0) | (d_hi > 0))
        if free and terms is not None and np.any(terms.w_phi > 0):
            jx = ev.jac[3::6]
            dp = ev.err[:, 3] - terms.phi_ref
            cost += per_block(terms.w_phi * dp**2)
            grad += (2 * terms.w_phi * dp) @ jx
            H += (jx.T * (2 * terms.w_phi)) @ jx
        if terms is not None and terms.w_m > 0 and terms.tangent is not None:
            q0, g_m = terms.tangent
            cost -= terms.w_m * np.add.reduceat(g_m * (ev.q - q0), self.block_start)
            grad -= terms.w_m * g_m
        elif terms is not None and terms.w_m > 0:
            logm, g_m = manip_gradient.log_manipulability(ev.jac_local, self.arm_start, self.arm_stop, terms.m_floor)
            if terms.linear:
                g_m = self._linear_m_gradient(ev.jac_local, terms.m_floor, logm, g_m)
                logm = np.exp(logm)
            cost -= terms.w_m * per_block(logm)
            grad -= terms.w_m * g_m
        if free:
            phi = ev.err[:, 3]
            d = np.abs(phi) - p.free_bound
            if (d > 0).any():
                d = np.maximum(d, 0.0)
                jx = ev.jac[3::6]  # (A, nq) d phi / dq; each row is zero outside its arm
                cost += per_block(p.w_lim * d**2)
                grad += (2 * p.w_lim * d * np.sign(phi)) @ jx
                H += (jx.T * (2 * p.w_lim * (d > 0))) @ jx
        H[self._diag, self._diag] += diag
        held = self.held
        if held.any():  # held joints: no gradient, and a unit row and column (their step is zero)
            grad[held] = 0.0
            H[held, :] = 0.0
            H[:, held] = 0.0
            H[held, held] = 1.0
        for b in np.flatnonzero(self._curved):
            # the residuals' curvature where the sum stays positive definite (the kernel's test, pivot by pivot)
            s, e = self.block_start[b], self.block_stop[b]
            live = ~held[s:e]
            Hs = H[s:e, s:e] + self.residual_curvature(ev, free)[s:e, s:e] * np.outer(live, live)
            floor = np.where(live, 0.2 * self.w_reg[s:e], 0.5)
            if kernels.cholesky_pd(Hs.copy(), floor):
                H[s:e, s:e] = Hs
        ev.cost, ev.grad, ev.hess = cost, grad, H

    def residual_curvature(self, ev: Evaluation, free: bool) -> np.ndarray:
        """(nq, nq): w_err sum_i r_i Hessian(r_i) over every block of several arms (zero elsewhere), at ``ev``."""
        if ev.rot is None:
            raise RuntimeError("an evaluation without the tools' rotations")
        if ev.jinv is None:  # a compiled solve's solution: its errors' Jr^-1 as pose_errors gives them
            ev.jinv = np.empty((self.A, 3, 3))
            for a in range(self.A):
                so3_kernels.jlog3(np.ascontiguousarray(ev.err[a, 3:]), ev.jinv[a])
        curvature.residual_curvature(
            ev.err,
            ev.jac,
            ev.jac_local,
            ev.rot,
            ev.jinv,
            bool(free),
            self.params.w_err,
            self.block_start,
            self.block_stop,
            self.blocks.arm_ptr,
            self.blocks.arms,
            self._curved,
            self.held,
            self._curv,
        )
        return self._curv

    def newton(
        self, ev: Evaluation, q_ref: np.ndarray, free: bool, terms: FreeAngleTerms | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(cost per block, residual per block, Newton step) at ``ev``. The residual is the gradient norm, except
        that a block whose quadratic model promises a decrease below ``FLOOR`` counts as converged: past that
        point the cost cannot fall measurably and the line search would only spin."""
        p = self.params
        B = self._B
        cost, gnorm, dec, step = np.empty(B), np.empty(B), np.empty(B), np.empty(self.cell.nq)
        t = self._no_terms if terms is None else terms
        if t.w_m <= 0.0:
            logm, grad_m, q_lin = self._no_logm, self._no_grad, ev.q
        elif t.tangent is not None:
            logm, (q_lin, grad_m) = self._no_logm, t.tangent
        elif ev.logm is not None and ev.grad_logm is not None:
            logm, grad_m, q_lin = ev.logm, ev.grad_logm, ev.q
        else:
            raise RuntimeError("an evaluation without log m for an objective with the m term")
        curv = self.residual_curvature(ev, free) if self._any_curved else self._curv
        kernels.newton_system(
            ev.err,
            ev.jac,
            ev.q,
            q_ref,
            self.block_start,
            self.block_stop,
            self.blocks.arm_ptr,
            self.blocks.arms,
            self.lo_m,
            self.hi_m,
            p.w_err,
            self.w_reg,
            p.w_lim,
            self.held,
            free,
            p.free_bound,
            t.w_phi,
            t.phi_ref,
            t.w_m,
            logm,
            grad_m,
            q_lin,
            curv,
            self._curved,
            cost,
            gnorm,
            dec,
            step,
        )
        gnorm = np.where(dec < DECREMENT_FLOOR, 0.0, gnorm)
        if not np.isfinite(step).all():
            # a block whose system is not finite (its log m term at a singular configuration, m = 0) has no step:
            # it stays where it is, counted converged, and no NaN reaches the kinematics (seen: D's twin, after
            # an upside-down payload target, stepped to NaN and the next evaluation raised)
            bad = np.zeros(B, dtype=bool)
            np.logical_or.at(bad, self.block_of, ~np.isfinite(step))
            step[bad[self.block_of]] = 0.0
            gnorm[bad] = 0.0
        return cost, gnorm, step

    def solve(
        self,
        targets: list[pin.SE3],
        q_init: np.ndarray,
        q_ref: np.ndarray,
        free: bool,
        max_iterations: int | None = None,
        terms: FreeAngleTerms | None = None,
        positions: np.ndarray | None = None,
        arrays: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> IKResult:
        """``positions`` (A, 3): the targets' translations where the caller has them already; ``arrays``: both
        of ``target_arrays``, where the caller has them (a frame that solves for the same targets twice)."""
        t0 = time.perf_counter()
        p = self.params
        max_it = p.max_iterations if max_iterations is None else max_iterations
        q_ref = self.regularization_target(q_ref)
        rot_T, pos_t = self.target_arrays(targets, positions) if arrays is None else arrays
        q_init = self.clip(q_init)  # a new array
        if self.hold is not None:
            q_init[self.diff_q] = self.hold
        if self.compiled and (terms is None or terms.w_m <= 0.0 or terms.tangent is not None):
            ev, cost, iterations, converged = self._solve_compiled(q_init, rot_T, pos_t, q_ref, free, max_it, terms)
        else:
            ev, cost, iterations, converged = self._solve_reference(q_init, rot_T, pos_t, q_ref, free, max_it, terms)
        ev.cost = cost
        e = ev.err
        sq = e * e
        rot_err = np.sqrt(sq[:, 4:].sum(axis=1) if free else sq[:, 3:].sum(axis=1))
        arm_block = self.blocks.arm_block
        return IKResult(
            ev.q,
            iterations[arm_block] if self._coupled else iterations,
            converged[arm_block] if self._coupled else converged,
            np.sqrt(sq[:, :3].sum(axis=1)),
            rot_err,
            e[:, 3].copy(),
            ev,
            time.perf_counter() - t0,
            cost,
        )

    def target_arrays(
        self, targets: list[pin.SE3], positions: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(rot_T (A, 3, 3), pos_t (A, 3)): the targets as a solve takes them, their rotations transposed."""
        rot_T = np.array([t.rotation.T for t in targets])
        pos_t = np.array([t.translation for t in targets]) if positions is None else positions
        return rot_T, pos_t

    def loop_constants(
        self,
        q_ref: np.ndarray,
        w_phi: np.ndarray,
        phi_ref: np.ndarray,
        w_m: float = 0.0,
        grad_m: np.ndarray | None = None,
    ) -> tuple:
        """The Newton system's constants over a compiled solve (ik_loop.solve_loop's ``ns``) for regularisation
        target ``q_ref`` (as ``regularization_target`` gives it) and D's spring; ``w_m`` > 0 with the m term
        linearised, its gradient ``grad_m``."""
        p = self.params
        return (
            np.asarray(q_ref, dtype=float),
            self.block_start,
            self.block_stop,
            self.blocks.arm_ptr,
            self.blocks.arms,
            self.lo_m,
            self.hi_m,
            float(p.w_err),
            self.w_reg,
            float(p.w_lim),
            self.held,
            float(p.free_bound),
            np.asarray(w_phi, dtype=float),
            np.asarray(phi_ref, dtype=float),
            float(w_m),
            self._no_logm,
            np.asarray(self._no_grad if grad_m is None else grad_m, dtype=float),
            DECREMENT_FLOOR,
            self._curved,
            self._any_curved,
        )

    def _solve_compiled(
        self,
        q_init: np.ndarray,
        rot_T: np.ndarray,
        pos_t: np.ndarray,
        q_ref: np.ndarray,
        free: bool,
        max_it: int,
        terms: FreeAngleTerms | None,
    ) -> tuple[Evaluation, np.ndarray, np.ndarray, np.ndarray]:
        """``_solve_reference`` in one compiled call (ik_loop.py), to the bit."""
        p = self.params
        t = self._no_terms if terms is None else terms
        tangent = t.w_m > 0.0 and t.tangent is not None
        q_lin, grad_m = t.tangent if tangent and t.tangent is not None else (q_init, self._no_grad)
        ns = self.loop_constants(q_ref, t.w_phi, t.phi_ref, t.w_m if tangent else 0.0, grad_m)
        A, nq, B = self.A, self.cell.nq, self._B
        rot, pos = np.empty((A, 3, 3)), np.empty((A, 3))
        ev = Evaluation(np.empty(nq), np.empty((A, 6)), np.empty((6 * A, nq)), np.empty((A, 6, nq)), rot=rot)
        cost, iterations, converged = np.empty(B), np.empty(B, dtype=np.int64), np.empty(B, dtype=np.bool_)
        ik_loop.solve_loop(
            q_init,
            rot_T,
            pos_t,
            self._tool_args,
            ns,
            free,
            tangent,
            np.asarray(q_lin, dtype=float),
            self.block_of,
            self.lo,
            self.hi,
            float(p.residual),
            int(max_it),
            (ev.q, rot, pos, ev.jac_local, ev.err, ev.jac, cost, iterations, converged),
        )
        return ev, cost, iterations, converged

    def _solve_reference(
        self,
        q_init: np.ndarray,
        rot_T: np.ndarray,
        pos_t: np.ndarray,
        q_ref: np.ndarray,
        free: bool,
        max_it: int,
        terms: FreeAngleTerms | None,
    ) -> tuple[Evaluation, np.ndarray, np.ndarray, np.ndarray]:
        """Newton's method with the backtracking line search, in Python: what ik_loop compiles, statement for
        statement; the evaluation, cost per block, iterations and convergence per block at the solution."""
        p = self.params
        ev = self.evaluate(q_init, rot_T, pos_t, terms)
        cost, gnorm, step = self.newton(ev, q_ref, free, terms)
        iterations = np.zeros(self._B, dtype=int)
        converged = gnorm < p.residual
        for _ in range(max_it):
            if converged.all():
                break
            active = ~converged
            alpha = active.astype(float)
            for _ls in range(ik_loop.HALVINGS):
                q_new = self.clip(ev.q + alpha[self.block_of] * step)
                ev_new = self.evaluate(q_new, rot_T, pos_t, terms)
                cost_new, gnorm_new, step_new = self.newton(ev_new, q_ref, free, terms)
                worse = (cost_new > cost * ik_loop.ARMIJO_REL + ik_loop.ARMIJO_ABS) & active
                if not worse.any():
                    break
                alpha[worse] *= 0.5
            else:
                # No decrease even for tiny steps: those blocks sit at a minimum already (to rounding).
                converged = converged | worse
                alpha[worse] = 0.0
                q_new = self.clip(ev.q + alpha[self.block_of] * step)
                ev_new = self.evaluate(q_new, rot_T, pos_t, terms)
                cost_new, gnorm_new, step_new = self.newton(ev_new, q_ref, free, terms)
            iterations[active] += 1
            ev, cost, gnorm, step = ev_new, cost_new, gnorm_new, step_new
            converged = converged | (gnorm < p.residual)
        return ev, cost, iterations, converged
