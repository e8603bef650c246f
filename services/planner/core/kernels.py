"""Compiled inner loops of the IK and the manipulability step (numba).

A frame is a handful of small dense problems (6x6, 7x7); numpy spends more time entering each call than
computing, so the per-block cost, gradient, Gauss-Newton Hessian and Newton step are one compiled call here.
Each block (kinematics/blocks.py: one arm, or the arms sharing a mobile base) owns a contiguous range of q,
and arm a rows 6a..6a+5 of the error and Jacobian. The Python reference of the same maths is
``ik.CellIK.objective_reference`` (tests compare them).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)


@nb.njit(cache=True, inline="always")
def _pivot_squared(H, j):
    """The square of the j-th pivot of H's Cholesky factor, columns 0..j-1 of it already in H's lower triangle."""
    s = H[j, j]
    for k in range(j):
        s -= H[j, k] * H[j, k]
    return s


@nb.njit(cache=True, inline="always")
def _factor_column(H, j, d):
    """Column j of the factor in place: the pivot ``d`` on the diagonal, the entries below it."""
    H[j, j] = d
    for i in range(j + 1, H.shape[0]):
        t = H[i, j]
        for k in range(j):
            t -= H[i, k] * H[j, k]
        H[i, j] = t / d


@nb.njit(cache=True)
def _cholesky_solve(H, g, out):
    """Solve H x = g for a small symmetric positive definite H (overwritten with its factor)."""
    for j in range(H.shape[0]):
        s = _pivot_squared(H, j)
        if s <= 1e-300:
            s = 1e-300
        _factor_column(H, j, np.sqrt(s))
    _solve_factored(H, g, out)


@nb.njit(cache=True)
def cholesky_pd(H, floor):
    """Factor H in place (its lower triangle becomes L, L L^T = H) and say whether every pivot exceeded
    ``floor[j]`` (else H is not, or barely, positive definite, and its factor is not to be used)."""
    for j in range(H.shape[0]):
        s = _pivot_squared(H, j)
        if not s > floor[j]:
            return False
        _factor_column(H, j, np.sqrt(s))
    return True


@nb.njit(cache=True)
def _solve_factored(L, g, out):
    """Solve (L L^T) x = g with L the lower Cholesky factor left by ``_cholesky_solve`` (the same substitutions)."""
    n = L.shape[0]
    for i in range(n):
        t = g[i]
        for k in range(i):
            t -= L[i, k] * out[k]
        out[i] = t / L[i, i]
    for i in range(n - 1, -1, -1):
        t = out[i]
        for k in range(i + 1, n):
            t -= L[k, i] * out[k]
        out[i] = t / L[i, i]


@nb.njit(cache=True)
def _segments(n, s, held, jac, arm_ptr, block_arms, b, label, seg):
    """The runs of block b's joints (s .. s + n) whose Hessian rows couple only among themselves: each held joint
    alone (its unit row and column), each arm's own live joints (the arm's Jacobian nonzero there), as
    ``seg[0..m]`` boundaries (m returned). Where a live joint is an arm's and another's (a base the IK solves), or
    an arm's joints are not one run, the block is one run. Across runs the Hessian's entries are zero, so a
    Cholesky factor over each run alone is the whole block's: its other entries are zeros, whose products
    subtract nothing from the rest (the same doubles; only zeros may differ in sign)."""
    for j in range(n):
        label[j] = -2 if held[s + j] else -1
    for ia in range(arm_ptr[b], arm_ptr[b + 1]):
        a = block_arms[ia]
        r0 = 6 * a
        for j in range(n):
            if held[s + j]:
                continue
            for row in range(6):
                if jac[r0 + row, s + j] != 0.0:
                    if label[j] >= 0:
                        seg[0], seg[1] = 0, n
                        return 1
                    label[j] = ia
                    break
    m = 0
    seg[0] = 0
    for j in range(1, n):
        if label[j] == -2 or label[j] != label[j - 1] or label[j] == -1:
            m += 1
            seg[m] = j
    m += 1
    seg[m] = n
    # a label that comes back after another run: not one run of its own
    for i in range(m):
        li = label[seg[i]]
        if li < 0:
            continue
        for k in range(i + 1, m):
            if label[seg[k]] == li:
                seg[0], seg[1] = 0, n
                return 1
    return m


@nb.njit(cache=True)
def _cholesky_pd_runs(H, floor, seg, m):
    """``cholesky_pd`` over each run of ``seg`` alone (see ``_segments``)."""
    for r in range(m):
        a, e = seg[r], seg[r + 1]
        for j in range(a, e):
            s = H[j, j]
            for k in range(a, j):
                s -= H[j, k] * H[j, k]
            if not s > floor[j]:
                return False
            d = np.sqrt(s)
            H[j, j] = d
            for i in range(j + 1, e):
                t = H[i, j]
                for k in range(a, j):
                    t -= H[i, k] * H[j, k]
                H[i, j] = t / d
    return True


@nb.njit(cache=True)
def _cholesky_solve_runs(H, g, out, seg, m):
    """``_cholesky_solve`` over each run of ``seg`` alone (see ``_segments``)."""
    for r in range(m):
        a, e = seg[r], seg[r + 1]
        for j in range(a, e):
            s = H[j, j]
            for k in range(a, j):
                s -= H[j, k] * H[j, k]
            if s <= 1e-300:
                s = 1e-300
            d = np.sqrt(s)
            H[j, j] = d
            for i in range(j + 1, e):
                t = H[i, j]
                for k in range(a, j):
                    t -= H[i, k] * H[j, k]
                H[i, j] = t / d
    _solve_factored_runs(H, g, out, seg, m)


@nb.njit(cache=True)
def _solve_factored_runs(L, g, out, seg, m):
    """``_solve_factored`` over each run of ``seg`` alone (see ``_segments``)."""
    for r in range(m):
        a, e = seg[r], seg[r + 1]
        for i in range(a, e):
            t = g[i]
            for k in range(a, i):
                t -= L[i, k] * out[k]
            out[i] = t / L[i, i]
        for i in range(e - 1, a - 1, -1):
            t = out[i]
            for k in range(i + 1, e):
                t -= L[k, i] * out[k]
            out[i] = t / L[i, i]


@nb.njit(cache=True)
def newton_system(
    err,
    jac,
    q,
    q_ref,
    block_start,
    block_stop,
    arm_ptr,
    block_arms,
    lo_m,
    hi_m,
    w_err,
    w_reg,
    w_lim,
    held,
    free,
    free_bound,
    w_phi,
    phi_ref,
    w_m,
    logm,
    grad_m,
    q_lin,
    curv,
    curved,
    cost,
    grad_norm,
    decrement,
    step,
):
    """Per block b (joints block_start[b]:block_stop[b], arms block_arms[arm_ptr[b]:arm_ptr[b + 1]]): cost,
    gradient norm, Newton decrement -g.step (the decrease the quadratic model promises) and the Newton step
    -H^-1 g (written into ``step``'s block). Every arm of the block adds its residuals (its pose error, D's
    terms, its free-angle bound) over the block's joints; on a block of one arm the arithmetic is that arm's
    alone, in the same order. A ``held`` joint gets no gradient and no step.

    Scenario D's terms (zero for A, B and C, whose arithmetic they then leave untouched): in the free mode a
    spring w_phi[a] (phi - phi_ref[a])^2 on the free angle, and -w_m (sum_a logm[a] + grad_m . (q - q_lin))
    over the block's joints: log m and its gradient (summed over the block's arms) evaluated by the caller at q
    (then q_lin = q), or log m's tangent at q_lin (then logm = 0). It adds no curvature: the regulariser's holds
    the step.

    A block with ``curved[b]`` (one of several arms: curvature.py says why) adds ``curv``'s entries over its
    joints, the residuals' own curvature, to its Hessian where the sum stays positive definite (every Cholesky
    pivot above a tenth of the joint's 2 w_reg); else its Hessian is Gauss-Newton's, as on every other block."""
    mode = np.full(block_start.shape[0], FULL, dtype=np.int8)
    newton_blocks(
        err,
        jac,
        q,
        q_ref,
        block_start,
        block_stop,
        arm_ptr,
        block_arms,
        lo_m,
        hi_m,
        w_err,
        w_reg,
        w_lim,
        held,
        free,
        free_bound,
        w_phi,
        phi_ref,
        w_m,
        logm,
        grad_m,
        q_lin,
        curv,
        curved,
        cost,
        grad_norm,
        decrement,
        step,
        mode,
    )


FULL = 2  # newton_blocks' modes per block: the whole system and its step
COST = 1  # its cost and gradient norm only (decrement inf, step zero): a trial point the line search may refuse,
# or one whose gradient says it has converged, needs no Hessian
SKIP = 0  # nothing written


@nb.njit(cache=True)
def newton_blocks(
    err,
    jac,
    q,
    q_ref,
    block_start,
    block_stop,
    arm_ptr,
    block_arms,
    lo_m,
    hi_m,
    w_err,
    w_reg,
    w_lim,
    held,
    free,
    free_bound,
    w_phi,
    phi_ref,
    w_m,
    logm,
    grad_m,
    q_lin,
    curv,
    curved,
    cost,
    grad_norm,
    decrement,
    step,
    mode,
):
    """``newton_system`` for the blocks ``mode[b]`` asks for: FULL, COST or SKIP. A block's cost and gradient
    norm are the same doubles in FULL and COST; the decrement and step only FULL computes."""
    B = block_start.shape[0]
    n_max = 0
    for b in range(B):
        n_max = max(n_max, block_stop[b] - block_start[b])
    label = np.empty(n_max, dtype=np.int64)
    seg = np.empty(n_max + 1, dtype=np.int64)
    for b in range(B):
        if mode[b] == SKIP:
            continue
        full = mode[b] == FULL
        s, e = block_start[b], block_stop[b]
        n = e - s
        H = np.zeros((n, n)) if full else np.zeros((1, 1))
        g = np.zeros(n)
        c = 0.0
        several = arm_ptr[b + 1] - arm_ptr[b] > 1
        live = np.empty(n, dtype=np.int64)
        for ia in range(arm_ptr[b], arm_ptr[b + 1]):
            a = block_arms[ia]
            r0 = 6 * a
            if several:
                # an arm of a shared block: its Jacobian is zero on the other arms' joints, whose products add
                # nothing; only its own columns are summed (in the same order), and of those not the held ones,
                # whose rows and columns are replaced below
                nl = 0
                for j in range(n):
                    if held[s + j]:
                        continue
                    for row in range(6):
                        if jac[r0 + row, s + j] != 0.0:
                            live[nl] = j
                            nl += 1
                            break
                for row in range(6):
                    if free and row == 3:
                        continue
                    r = err[a, row]
                    c += w_err * r * r
                    for jl in range(nl):
                        j = live[jl]
                        jj = jac[r0 + row, s + j]
                        g[j] += 2.0 * w_err * jj * r
                        if full:
                            for kl in range(jl + 1):
                                k = live[kl]
                                H[j, k] += 2.0 * w_err * jj * jac[r0 + row, s + k]
                if free and w_phi[a] > 0.0:
                    # over the arm's own live joints as well: elsewhere its row is zero (or held), and the
                    # zeros it adds change no sum
                    dp = err[a, 3] - phi_ref[a]
                    c += w_phi[a] * dp * dp
                    for jl in range(nl):
                        j = live[jl]
                        jj = jac[r0 + 3, s + j]
                        g[j] += 2.0 * w_phi[a] * dp * jj
                        if full:
                            for kl in range(jl + 1):
                                k = live[kl]
                                H[j, k] += 2.0 * w_phi[a] * jj * jac[r0 + 3, s + k]
                continue
            for row in range(6):
                if free and row == 3:
                    continue
                r = err[a, row]
                c += w_err * r * r
                for j in range(n):
                    jj = jac[r0 + row, s + j]
                    g[j] += 2.0 * w_err * jj * r
                    if full:
                        for k in range(j + 1):
                            H[j, k] += 2.0 * w_err * jj * jac[r0 + row, s + k]
            if free and w_phi[a] > 0.0:
                dp = err[a, 3] - phi_ref[a]
                c += w_phi[a] * dp * dp
                for j in range(n):
                    jj = jac[r0 + 3, s + j]
                    g[j] += 2.0 * w_phi[a] * dp * jj
                    if full:
                        for k in range(j + 1):
                            H[j, k] += 2.0 * w_phi[a] * jj * jac[r0 + 3, s + k]
        if w_m > 0.0:
            lin = logm[block_arms[arm_ptr[b]]]
            for ia in range(arm_ptr[b] + 1, arm_ptr[b + 1]):
                lin += logm[block_arms[ia]]
            for j in range(n):
                lin += grad_m[s + j] * (q[s + j] - q_lin[s + j])
                g[j] -= w_m * grad_m[s + j]
            c -= w_m * lin
        if free:
            for ia in range(arm_ptr[b], arm_ptr[b + 1]):
                a = block_arms[ia]
                r0 = 6 * a
                phi = err[a, 3]
                d = abs(phi) - free_bound
                if d > 0.0:
                    sgn = 1.0 if phi > 0 else -1.0
                    c += w_lim * d * d
                    for j in range(n):
                        jj = jac[r0 + 3, s + j]
                        g[j] += 2.0 * w_lim * d * sgn * jj
                        if full:
                            for k in range(j + 1):
                                H[j, k] += 2.0 * w_lim * jj * jac[r0 + 3, s + k]
        for j in range(n):
            qj = q[s + j]
            dq = qj - q_ref[s + j]
            c += w_reg[s + j] * dq * dq
            g[j] += 2.0 * w_reg[s + j] * dq
            if full:
                H[j, j] += 2.0 * w_reg[s + j]
            d_lo = lo_m[s + j] - qj
            if d_lo > 0.0:
                c += w_lim * d_lo * d_lo
                g[j] -= 2.0 * w_lim * d_lo
                if full:
                    H[j, j] += 2.0 * w_lim
            d_hi = qj - hi_m[s + j]
            if d_hi > 0.0:
                c += w_lim * d_hi * d_hi
                g[j] += 2.0 * w_lim * d_hi
                if full:
                    H[j, j] += 2.0 * w_lim
        if not full:
            gn = 0.0
            for j in range(n):
                if held[s + j]:
                    continue
                gn += g[j] * g[j]
            cost[b] = c
            grad_norm[b] = np.sqrt(gn)
            decrement[b] = np.inf
            for j in range(n):
                step[s + j] = 0.0
            continue
        for j in range(n):
            for k in range(j):
                H[k, j] = H[j, k]
        for j in range(n):
            if held[s + j]:
                # a joint held where it is (a base the heading planner drives): no step, no gradient
                for k in range(n):
                    H[j, k] = 0.0
                    H[k, j] = 0.0
                H[j, j] = 1.0
                g[j] = 0.0
        # the runs of joints the Hessian couples (a held base's block: its two arms apart); one run elsewhere
        m = 1
        seg[0], seg[1] = 0, n
        if several:
            m = _segments(n, s, held, jac, arm_ptr, block_arms, b, label, seg)
        factored = False  # Lf holds H's Cholesky factor already (the curved blocks' test made it)
        Lf = H
        if curved[b]:
            Hs = H.copy()
            floor = np.empty(n)
            for j in range(n):
                floor[j] = 0.2 * w_reg[s + j]
                if held[s + j]:
                    floor[j] = 0.5  # its unit row and column
                    continue
                for k in range(n):
                    if not held[s + k]:
                        Hs[j, k] += curv[s + j, s + k]
            Lf = Hs.copy()
            if _cholesky_pd_runs(Lf, floor, seg, m):
                H = Hs
                factored = True  # every pivot above its floor: _cholesky_solve's factor, to the bit
        gn = 0.0
        for j in range(n):
            gn += g[j] * g[j]
            g[j] = -g[j]
        cost[b] = c
        grad_norm[b] = np.sqrt(gn)
        x = np.zeros(n)
        if factored:
            _solve_factored_runs(Lf, g, x, seg, m)
        else:
            Hc = H.copy()
            _cholesky_solve_runs(Hc, g, x, seg, m)
        # A zone the step would enter but whose penalty is not active here is invisible to this model, so the
        # step leaps far past its edge. Solve once more with the penalty of every zone the step enters, as if
        # active (its Gauss-Newton model): the step then stops near the edge.
        entered = False
        if free:
            for ia in range(arm_ptr[b], arm_ptr[b + 1]):
                a = block_arms[ia]
                r0 = 6 * a
                phi = err[a, 3]
                if abs(phi) <= free_bound:
                    dphi = 0.0
                    for j in range(n):
                        dphi += jac[r0 + 3, s + j] * x[j]
                    if abs(phi + dphi) > free_bound:
                        entered = True
                        edge = free_bound if phi + dphi > 0 else -free_bound
                        for j in range(n):
                            if held[s + j]:
                                continue
                            jj = jac[r0 + 3, s + j]
                            g[j] -= 2.0 * w_lim * (phi - edge) * jj
                            for k in range(n):
                                if not held[s + k]:
                                    H[j, k] += 2.0 * w_lim * jj * jac[r0 + 3, s + k]
        for j in range(n):
            qj, xj = q[s + j], x[j]
            if not held[s + j] and lo_m[s + j] <= qj <= hi_m[s + j]:
                if qj + xj > hi_m[s + j]:
                    entered = True
                    g[j] -= 2.0 * w_lim * (qj - hi_m[s + j])
                    H[j, j] += 2.0 * w_lim
                elif qj + xj < lo_m[s + j]:
                    entered = True
                    g[j] -= 2.0 * w_lim * (qj - lo_m[s + j])
                    H[j, j] += 2.0 * w_lim
        if entered:
            _cholesky_solve_runs(H, g, x, seg, m)
        dec = 0.0
        for j in range(n):
            step[s + j] = x[j]
            dec += g[j] * x[j]  # g holds -gradient (of the model) here
        decrement[b] = dec


@nb.njit(cache=True)
def _det(M):
    """Determinant by Gaussian elimination with partial pivoting (M is overwritten)."""
    n = M.shape[0]
    det = 1.0
    for c in range(n):
        p = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if M[p, c] == 0.0:
            return 0.0
        if p != c:
            for k in range(n):
                t = M[c, k]
                M[c, k] = M[p, k]
                M[p, k] = t
            det = -det
        det *= M[c, c]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            for k in range(c, n):
                M[r, k] -= f * M[c, k]
    return det


@nb.njit(cache=True)
def _jjt(jac_local, a, s, e):
    M = np.empty((6, 6))
    jjt_into(jac_local, a, s, e, M)
    return M


@nb.njit(cache=True)
def jjt_into(jac_local, a, s, e, M):
    """M (6, 6) = J J^T of arm ``a``'s LOCAL Jacobian over columns s:e (every entry written). Each entry sums its
    columns in their order; a column of zeros (a shared block's other arm's joints) adds nothing and is left out,
    which gives the same doubles."""
    for i in range(6):
        for j in range(i + 1):
            M[i, j] = 0.0
    for k in range(s, e):
        zero = True
        for i in range(6):
            if jac_local[a, i, k] != 0.0:
                zero = False
                break
        if zero:
            continue
        for i in range(6):
            x = jac_local[a, i, k]
            for j in range(i + 1):
                M[i, j] += x * jac_local[a, j, k]
    for i in range(6):
        for j in range(i):
            M[j, i] = M[i, j]


@nb.njit(cache=True)
def manipulability(jac_local, arm_start, arm_stop, out):
    """m = sqrt(det(J J^T)) per arm."""
    for a in range(arm_start.shape[0]):
        d = _det(_jjt(jac_local, a, arm_start[a], arm_stop[a]))
        out[a] = np.sqrt(d) if d > 0.0 else 0.0


@nb.njit(cache=True)
def free_rotation_step(jac_local, arm_start, arm_stop, arm_ptr, block_arms, damping, scale, m_out, dq_out, held=None):
    """Per arm: m at q, and dq_out[a] = scale * J^T (J J^T + damping^2 I)^-1 E_a, with J the stacked LOCAL
    Jacobians of the arm's block (6 rows per arm of the block, over the block's joints) and E_a the unit
    rotation about arm a's local x: the joint motion that turns tool a about its bar and, to first order,
    holds every other tool of the block where it is. On a block of one arm J is the arm's own (the paper's
    J+ M). ``dq_out`` (A, nv) is zero outside each arm's block only if the caller zeroed it. ``held`` (nv,
    bool): columns J leaves out (a base the IK holds), as if they were zero: their terms are skipped, each a
    signed zero that changes no sum, so m and dq_out are the doubles of a copy with those columns zeroed
    (dq_out 0.0 there); None (numba prunes the test then): every column."""
    for b in range(arm_ptr.shape[0] - 1):
        p0, p1 = arm_ptr[b], arm_ptr[b + 1]
        k = p1 - p0
        a0 = block_arms[p0]
        s, e = arm_start[a0], arm_stop[a0]
        N = 6 * k
        M = np.zeros((N, N))
        for ri in range(N):
            ai, rr = block_arms[p0 + ri // 6], ri % 6
            for rj in range(ri + 1):
                aj, rc = block_arms[p0 + rj // 6], rj % 6
                t = 0.0
                for c in range(s, e):
                    if held is not None and held[c]:
                        continue
                    t += jac_local[ai, rr, c] * jac_local[aj, rc, c]
                M[ri, rj] = t
                M[rj, ri] = t
        for ia in range(k):
            a = block_arms[p0 + ia]
            d = _det(M[6 * ia : 6 * ia + 6, 6 * ia : 6 * ia + 6].copy())
            m_out[a] = np.sqrt(d) if d > 0.0 else 0.0
        for i in range(N):
            M[i, i] += damping * damping
        rhs = np.zeros(N)
        y = np.zeros(N)
        for ia in range(k):
            a = block_arms[p0 + ia]
            rhs[:] = 0.0
            rhs[6 * ia + 3] = 1.0
            if ia == 0:
                _cholesky_solve(M, rhs, y)  # factorises M in place
            else:
                _solve_factored(M, rhs, y)
            for c in range(s, e):
                t = 0.0
                if held is not None and held[c]:
                    dq_out[a, c] = scale * t
                    continue
                for ri in range(N):
                    t += jac_local[block_arms[p0 + ri // 6], ri % 6, c] * y[ri]
                dq_out[a, c] = scale * t
