"""The per-sample EKF cycle, compiled with numba (Pears 2000, §3 and the per-sample part of §4).

:func:`run_scan` runs one scan: for every range sample it predicts every feature (its line and
its two bounding rays) with the vehicle motion since the previous sample (eq. 2–12), tests
visibility (eq. 40–41), gates the sample against the visible and growing features (eq. 20–27),
updates the best match (eq. 28–30) and performs the track operations that happen at a sample:
add (bootstrap, eq. 31–39), grow, erode, split, merge, and the delete of a feature eroded away.
Scan-level deletes (variance, range, length) and the report are in :mod:`pipelines.lines.tracker`.

The state is a struct of arrays over ``C`` feature slots (``alive`` marks the used ones), owned by
:class:`pipelines.lines.tracker.LineTracker` and changed in place. Equations are those of
:mod:`pipelines.lines.model` (``base_link``, ρ ≥ 0); the scalar helpers here are checked
against that module by the tests.

Event rows ``ev[i] = (op, sample, id_a, id_b, reason, count)``: consecutive grows (or erosions of
the same end) of one feature are one row whose ``count`` says how many samples it covered.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# event op codes (tracker.OPS names them)
OP_ADD, OP_DELETE, OP_GROW, OP_ERODE, OP_SPLIT, OP_MERGE = 0, 1, 2, 3, 4, 5
# reason codes (tracker.REASONS words them)
R_BOOTSTRAP, R_ERODED_AWAY, R_GROW_END = 0, 10, 20
R_ERODE_START, R_ERODE_END, R_SPLIT, R_MERGE = 30, 31, 40, 50

# counts[] layout (tracker.COUNT_NAMES)
C_TOTAL, C_INVALID, C_MATCHED, C_UNMATCHED, C_BOOT_USED = 0, 1, 2, 3, 4
C_GATE_REJ_SAMPLES, C_GATE_REJ_PAIRS, C_BOOT_REJECTED, C_NO_SLOT = 5, 6, 7, 8
C_GROW_REJECTED = 9
N_COUNTS = 10

# per-scan state columns of ``scan_state`` (int64, C x 6)
S_VIS, S_GROW, S_AT_START, S_NMATCH, S_MISS, S_LAST_EV = 0, 1, 2, 3, 4, 5

TWO_PI = 2.0 * math.pi
SMALL_TURN_RAD = 1e-4


@njit(cache=True)
def wrap(a):
    """``a`` in (−π, π]."""
    if -math.pi < a <= math.pi:
        return a
    return a - TWO_PI * math.ceil((a - math.pi) / TWO_PI)


@njit(cache=True)
def motion(v, w, dt, out):
    """``out[:]`` = Δx, Δy, Δθ, ∂Δx/∂V, ∂Δx/∂θ̇, ∂Δy/∂V, ∂Δy/∂θ̇ (eq. 2–4)."""
    dth = w * dt
    if abs(dth) < SMALL_TURN_RAD:
        out[0] = v * dt * (1.0 - dth * dth / 6.0)
        out[1] = v * dt * 0.5 * dth * (1.0 - dth * dth / 12.0)
        out[3] = dt * (1.0 - dth * dth / 6.0)
        out[4] = -v * dt * dt * dt * w / 3.0
        out[5] = dt * 0.5 * dth * (1.0 - dth * dth / 12.0)
        out[6] = v * dt * dt * (0.5 - dth * dth / 8.0)
    else:
        s = math.sin(dth)
        c = math.cos(dth)
        out[0] = v * s / w
        out[1] = v * (1.0 - c) / w
        out[3] = s / w
        out[4] = v * (dt * c * w - s) / (w * w)
        out[5] = (1.0 - c) / w
        out[6] = v * (dt * s * w - (1.0 - c)) / (w * w)
    out[2] = dth


@njit(cache=True)
def predict_line_cov(x, P, m, dt, qv, qw, with_noise):
    """Eq. 6–12 in place on ``x`` (2,) and ``P`` (2, 2); ``m`` from :func:`motion`;
    ``qv, qw`` = N_V², N_θ̇² (densities); the result is normalised to ρ ≥ 0."""
    phi = x[1]
    c = math.cos(phi)
    s = math.sin(phi)
    dx = m[0]
    dy = m[1]
    # ∇f = [[1, f01], [0, 1]] (eq. 8)
    f01 = dx * s - dy * c
    p00 = P[0, 0] + 2.0 * f01 * P[0, 1] + f01 * f01 * P[1, 1]
    p01 = P[0, 1] + f01 * P[1, 1]
    p11 = P[1, 1]
    if with_noise and dt > 0.0:
        # ∇t = [[g0, g1], [0, −Δt]], Q = ∇t diag(qv, qw)/Δt ∇tᵀ (eq. 10–12)
        g0 = -(c * m[3] + s * m[5])
        g1 = -(c * m[4] + s * m[6])
        p00 += (g0 * g0 * qv + g1 * g1 * qw) / dt
        p01 += -g1 * dt * qw / dt
        p11 += dt * qw
    rho = x[0] - dx * c - dy * s
    phi = phi - m[2]
    if rho < 0.0:
        rho = -rho
        phi = phi + math.pi
        p01 = -p01
    x[0] = rho
    x[1] = wrap(phi)
    _set22(P, p00, p01, p11)


@njit(cache=True)
def predict_line_mean(x, m):
    c = math.cos(x[1])
    s = math.sin(x[1])
    rho = x[0] - m[0] * c - m[1] * s
    phi = x[1] - m[2]
    if rho < 0.0:
        rho = -rho
        phi = phi + math.pi
    x[0] = rho
    x[1] = wrap(phi)


@njit(cache=True)
def beam_line(ox, oy, alpha, out):
    """The beam through O_p along α as a normalised polar line."""
    phi = alpha + 0.5 * math.pi
    rho = ox * math.cos(phi) + oy * math.sin(phi)
    if rho < 0.0:
        rho = -rho
        phi = phi + math.pi
    out[0] = rho
    out[1] = wrap(phi)


@njit(cache=True)
def range_and_jacobian(rho, phi, ox, oy, alpha, out):
    """Eq. 20 and 23–25 for a beam from O_p = (ox, oy) along α: ``out`` = (r̂, ∂r̂/∂ρ, ∂r̂/∂φ).
    Returns False if the beam does not meet the line in front of O_p."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    cd = math.cos(phi - alpha)
    if abs(cd) < 1e-9:
        return False
    num = rho - ox * cphi - oy * sphi  # ρ − n·O_p = ρ − l cos φ − e sin φ + r₀ cos(φ − β)
    r_hat = num / cd
    if r_hat <= 0.0:
        return False
    out[0] = r_hat
    out[1] = 1.0 / cd
    out[2] = (ox * sphi - oy * cphi) / cd + r_hat * math.tan(phi - alpha)
    return True


@njit(cache=True)
def range_sigma_at(c0, c1, c2, r, smin):
    """σ_r(r) = max(c₀ + c₁ r + c₂ r², σ_min): a sample's range σ model (``LineTracker.
    range_sigma_model``) at range ``r`` (the kernel passes the predicted range r̂)."""
    s = c0 + c1 * r + c2 * r * r
    return s if s > smin else smin


_SQRT2 = math.sqrt(2.0)
_INV_SQRT2PI = 1.0 / math.sqrt(2.0 * math.pi)
_SPAN_FAR = 8.0  # a bound this many σ away cuts less than 1e-15 of the Gaussian


@njit(cache=True)
def span_truncation(r_hat, sr, rmin, rmax, out):
    """The range span's cut on one sample (ours; docs/lines.md, "Range span").

    A draw r = r̂ + σ ε outside [``rmin``, ``rmax``] is not reported (REP 117: ±inf), so a
    reported sample is N(r̂, σ²) truncated to the span, with α = (rmin − r̂)/σ,
    β = (rmax − r̂)/σ, Z = Φ(β) − Φ(α):
        E[r] = r̂ + m,  m = σ (φ(α) − φ(β)) / Z,
        Var[r] = σ² g,  g = 1 + (α φ(α) − β φ(β)) / Z − ((φ(α) − φ(β)) / Z)²,
    and ∂E[r]/∂r̂ = g. Linearised, r − r̂ − m = g ∇r̂ δx + w with Var w = σ² g, which is the
    pseudo-measurement ν' = (r − r̂ − m) / g of the untruncated model ∇r̂ δx with variance
    R' = σ² / g: the gate's NIS and the update are those of the truncated model exactly.

    A sample is reported only from a surface inside the span (the simulators, and a
    triangulation sensor's depth of field, report nothing from one beyond it), so r̂ outside
    the span is taken at its end: m and g stay those at the end (m = −σ √(2/π),
    g = 1 − 2/π one-sided), bounded, and the residual against r̂ still pulls the line back.

    ``out[0]`` := m, ``out[1]`` := g (m = 0, g = 1 where both bounds are ≥ 8 σ away).
    """
    rc = min(max(r_hat, rmin), rmax)
    a = (rmin - rc) / sr
    b = (rmax - rc) / sr
    if a <= -_SPAN_FAR and b >= _SPAN_FAR:
        out[0] = 0.0
        out[1] = 1.0
        return
    pa = 0.0
    apa = 0.0
    ca = 0.0
    if a > -_SPAN_FAR:
        pa = _INV_SQRT2PI * math.exp(-0.5 * a * a)
        apa = a * pa
        ca = 0.5 * math.erfc(-a / _SQRT2)
    pb = 0.0
    bpb = 0.0
    cb = 1.0
    if b < _SPAN_FAR:
        pb = _INV_SQRT2PI * math.exp(-0.5 * b * b)
        bpb = b * pb
        cb = 0.5 * math.erfc(-b / _SQRT2)
    z = cb - ca
    if not z > 1e-300:  # an empty span (range_min = range_max): nothing to model
        out[0] = 0.0
        out[1] = 1.0
        return
    lam = (pa - pb) / z
    g = 1.0 + (apa - bpb) / z - lam * lam
    out[0] = sr * lam
    out[1] = min(max(g, 1e-12), 1.0)


@njit(cache=True)
def bootstrap_resigma(px, py, ox, oy, al, bc, n, rho, phi, smin, sg):
    """``sg[:n]`` := each buffered sample's σ model at the range r̂ the line (ρ, φ) predicts
    for its beam (the measured range where the beam misses the line)."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    for i in range(n):
        cd = math.cos(phi - al[i])
        r = math.hypot(px[i] - ox[i], py[i] - oy[i])
        if abs(cd) >= 1e-9:
            r_hat = (rho - ox[i] * cphi - oy[i] * sphi) / cd
            if r_hat > 0.0:
                r = r_hat
        sg[i] = range_sigma_at(bc[i, 0], bc[i, 1], bc[i, 2], r, smin)


@njit(cache=True)
def intersect(rho1, phi1, rho2, phi2, out):
    """Eq. 40; False if the lines are (nearly) parallel."""
    det = math.sin(phi2 - phi1)
    if abs(det) < 1e-12:
        return False
    out[0] = (rho1 * math.sin(phi2) - rho2 * math.sin(phi1)) / det
    out[1] = (rho2 * math.cos(phi1) - rho1 * math.cos(phi2)) / det
    return True


@njit(cache=True)
def bootstrap_fit(px, py, ox, oy, al, sg, n, cx, cy, out_x, out_P):
    """§3.6.1 on ``n`` buffered samples (points, beam origins, directions, σ) about O_p = (cx, cy);
    returns the χ² of the fit (inf if the points fix no line). Mirrors bootstrap.bootstrap_line."""
    mx = 0.0
    my = 0.0
    for i in range(n):
        mx += px[i] - cx
        my += py[i] - cy
    gamma = math.atan2(my, mx)
    cg = math.cos(gamma)
    sgm = math.sin(gamma)
    sw = 0.0
    sws = 0.0
    swt = 0.0
    swss = 0.0
    swst = 0.0
    for i in range(n):
        qx = px[i] - cx
        qy = py[i] - cy
        t = qx * cg + qy * sgm
        s = -qx * sgm + qy * cg
        w = 1.0 / (sg[i] * sg[i])
        sw += w
        sws += w * s
        swt += w * t
        swss += w * s * s
        swst += w * s * t
    det = sw * swss - sws * sws
    if not det > 1e-12 * sw * max(swss, 1e-300):
        return np.inf
    a = (sw * swst - sws * swt) / det
    b = (swss * swt - sws * swst) / det
    k = 1.0 / math.sqrt(1.0 + a * a)
    nx = (cg + a * sgm) * k
    ny = (sgm - a * cg) * k
    rho = b * k + nx * cx + ny * cy  # eq. 32, 36
    phi = math.atan2(ny, nx)
    if rho < 0.0:
        rho = -rho
        phi = phi + math.pi
    phi = wrap(phi)
    # eq. 33–35 (vehicle frame, each ray from its own origin)
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    i00 = 0.0
    i01 = 0.0
    i11 = 0.0
    chi2 = 0.0
    for i in range(n):
        cd = math.cos(phi - al[i])
        if abs(cd) < 1e-9:
            return np.inf
        r_hat = (rho - ox[i] * cphi - oy[i] * sphi) / cd
        h0 = 1.0 / cd
        h1 = (ox[i] * sphi - oy[i] * cphi) / cd + r_hat * math.tan(phi - al[i])
        w = 1.0 / (sg[i] * sg[i])
        i00 += h0 * h0 * w
        i01 += h0 * h1 * w
        i11 += h1 * h1 * w
        r = math.hypot(px[i] - ox[i], py[i] - oy[i])
        chi2 += (r - r_hat) * (r - r_hat) * w
    dI = i00 * i11 - i01 * i01
    if not dI > 0.0:
        return np.inf
    out_x[0] = rho
    out_x[1] = phi
    out_P[0, 0] = i11 / dI
    out_P[0, 1] = -i01 / dI
    out_P[1, 0] = -i01 / dI
    out_P[1, 1] = i00 / dI
    return chi2


@njit(cache=True)
def ekf_update(X, P, j, nu, h0, h1, R):
    """Eq. 28–30 on feature j: W = P ∇hᵀ / S, x⁺ = x + W ν, P⁺ in Joseph form (= P − W S Wᵀ,
    kept PSD), then normalised to ρ ≥ 0."""
    S = h0 * h0 * P[j, 0, 0] + 2.0 * h0 * h1 * P[j, 0, 1] + h1 * h1 * P[j, 1, 1] + R
    w0 = (P[j, 0, 0] * h0 + P[j, 0, 1] * h1) / S
    w1 = (P[j, 1, 0] * h0 + P[j, 1, 1] * h1) / S
    X[j, 0] += w0 * nu  # eq. 28
    X[j, 1] += w1 * nu
    a00 = 1.0 - w0 * h0
    a01 = -w0 * h1
    a10 = -w1 * h0
    a11 = 1.0 - w1 * h1
    p00 = P[j, 0, 0]
    p01 = P[j, 0, 1]
    p11 = P[j, 1, 1]
    b00 = a00 * p00 + a01 * p01
    b01 = a00 * p01 + a01 * p11
    b10 = a10 * p00 + a11 * p01
    b11 = a10 * p01 + a11 * p11
    n00 = b00 * a00 + b01 * a01 + w0 * w0 * R
    n01 = b00 * a10 + b01 * a11 + w0 * w1 * R
    n11 = b10 * a10 + b11 * a11 + w1 * w1 * R
    if X[j, 0] < 0.0:
        X[j, 0] = -X[j, 0]
        X[j, 1] += math.pi
        n01 = -n01
    X[j, 1] = wrap(X[j, 1])
    P[j, 0, 0] = n00
    P[j, 0, 1] = n01
    P[j, 1, 0] = n01
    P[j, 1, 1] = n11


@njit(cache=True)
def kink_statistic(rho, phi, P, ex, ey, gox, goy, gal, gr, gR, n):
    """The growth test (ours): samples beyond a feature's end point E = (ex, ey), against a
    line that turns at E. Under "they lie on the feature's line" the innovations ν (n) have
    covariance S = H P Hᵀ + diag(R); the one-parameter alternative "a line through E turned
    by δ" changes them by a δ, a_i = ∂r̂_i/∂δ = [t·(E − O_i) + r̂_i sin(φ − α_i)] / cos(φ − α_i)
    (t = (−sin φ, cos φ)). Returns the likelihood-ratio statistic T = (aᵀS⁻¹ν)² / (aᵀS⁻¹a),
    χ²(1) under the feature's line (0 when the samples say nothing about a turn)."""
    cphi = math.cos(phi)
    sphi = math.sin(phi)
    H = np.zeros((n, 2))
    a = np.zeros(n)
    nu = np.zeros(n)
    for i in range(n):
        cd = math.cos(phi - gal[i])
        if abs(cd) < 1e-9:
            return 0.0
        r_hat = (rho - gox[i] * cphi - goy[i] * sphi) / cd
        H[i, 0] = 1.0 / cd
        H[i, 1] = (gox[i] * sphi - goy[i] * cphi) / cd + r_hat * math.tan(phi - gal[i])
        nu[i] = gr[i] - r_hat
        a[i] = (-sphi * (ex - gox[i]) + cphi * (ey - goy[i]) + r_hat * math.sin(phi - gal[i])) / cd
    S = H @ P @ H.T
    for i in range(n):
        S[i, i] += gR[i]
    ya = np.linalg.solve(S, a)
    den = a @ ya
    if not den > 0.0:
        return 0.0
    num = nu @ ya
    return num * num / den


@njit(cache=True)
def _grow_commit(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis, j, gox, goy, gal,
                 gr, gR, gcf, gk, gnis, ng, ncommit, smin, rmin, rmax, ray_min_sin, rj, tmp):
    """Apply the first ``ncommit`` buffered growth samples to feature j in order (eq. 28–30,
    σ_r at each one's predicted range), each moving the end ray to its beam (unless nearly
    parallel to the line); returns how many stay buffered."""
    for i in range(ncommit):
        if not range_and_jacobian(X[j, 0], X[j, 1], gox[i], goy[i], gal[i], rj):
            continue
        sr = range_sigma_at(gcf[i, 0], gcf[i, 1], gcf[i, 2], rj[0], smin)
        span_truncation(rj[0], sr, rmin, rmax, tmp)
        ekf_update(X, P, j, (gr[i] - rj[0] - tmp[0]) / tmp[1], rj[1], rj[2],
                   sr * sr / tmp[1])
        nis_out[nnis[0]] = gnis[i]
        nnis[0] += 1
        nupd[j] += 1
        st[j, S_NMATCH] += 1
        beam_line(gox[i], goy[i], gal[i], tmp)
        if abs(math.sin(tmp[1] - X[j, 1])) >= ray_min_sin:
            LM[j, 0] = tmp[0]
            LM[j, 1] = tmp[1]
            RAY[j, 1, 0] = tmp[0]
            RAY[j, 1, 1] = tmp[1]
            _set22(RP[j, 1], 0.0, 0.0, 0.0)
            _event(ev, nev, st, j, OP_GROW, gk[i], fid[j], -1, R_GROW_END)
    left = ng - ncommit
    for i in range(left):
        q = i + ncommit
        gox[i] = gox[q]
        goy[i] = goy[q]
        gal[i] = gal[q]
        gr[i] = gr[q]
        gR[i] = gR[q]
        gk[i] = gk[q]
        gnis[i] = gnis[q]
        for c in range(3):
            gcf[i, c] = gcf[q, c]
    return left


@njit(cache=True)
def _grow_reject(gox, goy, gal, gr, gcf, gk, ng, rec_fid, counts, bpx, bpy, box, boy, bal,
                 bcf, nbuf, nmax):
    """The buffered growth samples are not the feature's: unmatched, into the bootstrap window
    (in order, they may start the next face's feature); returns the window's new size."""
    for i in range(ng):
        rec_fid[gk[i]] = -1
        counts[C_MATCHED] -= 1
        counts[C_UNMATCHED] += 1
        counts[C_GROW_REJECTED] += 1
        if nbuf == nmax:
            for q in range(nmax - 1):
                bpx[q] = bpx[q + 1]
                bpy[q] = bpy[q + 1]
                box[q] = box[q + 1]
                boy[q] = boy[q + 1]
                bal[q] = bal[q + 1]
                for c in range(3):
                    bcf[q, c] = bcf[q + 1, c]
            nbuf = nmax - 1
        bpx[nbuf] = gox[i] + gr[i] * math.cos(gal[i])
        bpy[nbuf] = goy[i] + gr[i] * math.sin(gal[i])
        box[nbuf] = gox[i]
        boy[nbuf] = goy[i]
        bal[nbuf] = gal[i]
        for c in range(3):
            bcf[nbuf, c] = gcf[i, c]
        nbuf += 1
    return nbuf


@njit(cache=True)
def nis_against(rho, phi, P, ox, oy, al, r, R, out):
    """``out[i]``: the NIS of sample i against the line (ρ, φ) with covariance P, as the gate
    takes it (eq. 21–22, 27) with range variance ``R[i]``; NaN where its beam does not meet the
    line ahead."""
    rj = np.zeros(3)
    for i in range(r.shape[0]):
        if range_and_jacobian(rho, phi, ox[i], oy[i], al[i], rj):
            S = (rj[1] * rj[1] * P[0, 0] + 2.0 * rj[1] * rj[2] * P[0, 1]
                 + rj[2] * rj[2] * P[1, 1] + R[i])
            out[i] = (r[i] - rj[0]) ** 2 / S
        else:
            out[i] = np.nan


@njit(cache=True)
def best_turn(rho, phi, P, ox, oy, al, r, R, n, c_lo, c_hi, e_end, tmp, beam):
    """The change point of ``n`` samples (scan order) on the line (ρ, φ): the c in
    [c_lo, c_hi) whose turn statistic (:func:`kink_statistic`) for the samples c … n − 1 about
    the line's point on the beam of sample c − 1 (c = 0: the point ``e_end``, NaN for none) is
    largest. Returns (T, c); (−1, −1) when no c gives a statistic. The growth test's refusal
    (:func:`_grow_keep`) and the scan-level end test (``pipelines.lines.endtest``) use it."""
    best_t = -1.0
    best_c = -1
    for c in range(c_lo, c_hi):
        if c == 0:
            if not (e_end[0] == e_end[0]):  # NaN: no end point
                continue
            tmp[0] = e_end[0]
            tmp[1] = e_end[1]
        else:
            beam_line(ox[c - 1], oy[c - 1], al[c - 1], beam)
            if not intersect(rho, phi, beam[0], beam[1], tmp):
                continue
        t = kink_statistic(rho, phi, P, tmp[0], tmp[1], ox[c:], oy[c:], al[c:], r[c:], R[c:],
                           n - c)
        if t > best_t:
            best_t = t
            best_c = c
    return best_t, best_c


@njit(cache=True)
def _grow_keep(X, P, RAY, j, gox, goy, gal, gr, gR, n_test, ng, tmp, beam):
    """Of ``ng`` held growth samples that failed the growth test (``n_test`` ≥ ``ng`` with the
    turn evidence), how many before the turn are still feature j's: the change point c
    (0 ≤ c < ng, :func:`best_turn`; c = 0 turns at the end point). (A rejection of them all gave
    the next face's bootstrap the last samples of this one.)"""
    e_end = np.full(2, np.nan)
    if intersect(X[j, 0], X[j, 1], RAY[j, 1, 0], RAY[j, 1, 1], tmp):
        e_end[0] = tmp[0]
        e_end[1] = tmp[1]
    _, c = best_turn(X[j, 0], X[j, 1], P[j], gox, goy, gal, gr, gR, n_test, 0, ng, e_end, tmp,
                     beam)
    return max(c, 0)


@njit(cache=True)
def _grow_refuse(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis, alive, j, jfid,
                 gox, goy, gal, gr, gR, gcf, gk, gnis, ng, n_test, smin, rmin, rmax, ray_min_sin,
                 rj, tmp,
                 beam, rec_fid, counts, bpx, bpy, box, boy, bal, bcf, nbuf, nmax):
    """The held growth failed its test: the samples before the turn (:func:`_grow_keep`) are
    applied, the rest go to the bootstrap window; returns the window's new size."""
    if alive[j] == 1 and fid[j] == jfid and ng > 1:
        keep = _grow_keep(X, P, RAY, j, gox, goy, gal, gr, gR, n_test, ng, tmp, beam)
        if keep > 0:
            ng = _grow_commit(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis, j, gox,
                              goy, gal, gr, gR, gcf, gk, gnis, ng, keep, smin, rmin, rmax,
                              ray_min_sin, rj,
                              tmp)
    return _grow_reject(gox, goy, gal, gr, gcf, gk, ng, rec_fid, counts, bpx, bpy, box, boy,
                        bal, bcf, nbuf, nmax)


@njit(cache=True)
def _grow_test(X, P, RAY, j, gox, goy, gal, gr, gR, ng, tmp):
    """:func:`kink_statistic` of the buffered samples about feature j's end point."""
    if ng < 2 or not intersect(X[j, 0], X[j, 1], RAY[j, 1, 0], RAY[j, 1, 1], tmp):
        return 0.0
    return kink_statistic(X[j, 0], X[j, 1], P[j], tmp[0], tmp[1], gox, goy, gal, gr, gR, ng)


@njit(cache=True)
def _event(ev, nev, slot_state, j, op, k, ida, idb, reason):
    """Append an event (or extend the feature's last one if it is the same op and reason)."""
    last = slot_state[j, S_LAST_EV] if j >= 0 else -1
    if (last >= 0 and last < nev[0] and ev[last, 0] == op and ev[last, 4] == reason
            and (op == OP_GROW or op == OP_ERODE)):
        ev[last, 5] += 1
        return
    i = nev[0]
    if i >= ev.shape[0]:
        return
    ev[i, 0] = op
    ev[i, 1] = k
    ev[i, 2] = ida
    ev[i, 3] = idb
    ev[i, 4] = reason
    ev[i, 5] = 1
    nev[0] = i + 1
    if j >= 0:
        slot_state[j, S_LAST_EV] = i


@njit(cache=True)
def _endpoint_bearings(X, RAY, j, ox, oy, ux, uy, tmp, out):
    """Bearings δ of the feature's start and end point from O_p, relative to the beam u."""
    ok0 = intersect(X[j, 0], X[j, 1], RAY[j, 0, 0], RAY[j, 0, 1], tmp)
    if not ok0:
        return False
    dx = tmp[0] - ox
    dy = tmp[1] - oy
    out[0] = math.atan2(ux * dy - uy * dx, ux * dx + uy * dy)
    ok1 = intersect(X[j, 0], X[j, 1], RAY[j, 1, 0], RAY[j, 1, 1], tmp)
    if not ok1:
        return False
    dx = tmp[0] - ox
    dy = tmp[1] - oy
    out[1] = math.atan2(ux * dy - uy * dx, ux * dx + uy * dy)
    return True


@njit(cache=True)
def _free_slot(alive):
    for j in range(alive.shape[0]):
        if alive[j] == 0:
            return j
    return -1  # (a slot removed during this scan, code 2, keeps its last state for the report)


@njit(cache=True)
def run_scan(dt, theta_p, theta_h, ranges, sig_coef, valid, v, w, geom, fpar, ipar, chi2_tab,
             alive, fid, X, P, RAY, RP, nupd, LM, MS, st, next_id,
             ev, nev, nis_out, nnis, rec_rhat, rec_S, rec_fid, rec_nis, rec_sig, counts):
    """One scan through the EKF, changing the feature arrays in place.

    Args:
        dt, theta_p, theta_h, ranges: ``(N,)`` per sample (``dt[0]``: time from the
            tracker's current time to sample 0).
        sig_coef: ``(N, 3)`` each sample's range σ model (c₀, c₁, c₂), σ(r) = max(c₀ + c₁ r +
            c₂ r², σ_min) (:func:`range_sigma_at`), evaluated at each candidate feature's
            predicted range r̂ for the gate and the update (a σ from the measured range would
            be correlated with the sample's own noise and bias the line); a bootstrap window
            is fitted with σ at the measured ranges, then refitted with σ at the ranges its
            line predicts.
        valid: ``(N,)`` bool, the sample is usable.
        v, w: ``(N,)`` V_R (m/s) and θ̇_R (rad/s) over each sample's ``dt`` interval.
        geom: ``(4,)`` l, e, r₀, φ₀ (``base_link``).
        fpar: ``(14,)`` g², N_V², N_θ̇², merge m, bootstrap σ_φ bound, split window (rad),
            sweep sign s (+1: α increases through the scan), the largest beam-angle gap
            (rad) an invalid run may open inside a bootstrap window, the smallest
            |sin(beam, line)| of a bounding ray set by a measurement, σ_min (m), the growth
            test's χ²(1) bound, and the NIS bound under which a gate failure that stops a
            held growth joins its test as evidence of a turn, and the span [range_min,
            range_max] whose cut each sample's model takes (:func:`span_truncation`; −inf, inf:
            none).
        ipar: ``(4,)`` n (fewest bootstrap samples), split misses, most bootstrap samples,
            m of the growth test (0: no test, a feature grows at once as in the paper).
        chi2_tab: ``(most + 1,)`` the bootstrap χ²(m − 2) bound for a window of m samples.
        alive, fid, X, P, RAY, RP, nupd: the feature slots (C,), (C,), (C, 2), (C, 2, 2),
            (C, 2, 2) [slot, start/end, (ρ, φ)], (C, 2, 2, 2), (C,).
        LM, MS: ``(C, 2)`` scratch: beam line of the last match / of the first miss of a run.
        st: ``(C, 6)`` int64 per-scan state (S_* columns).
        next_id: ``(1,)`` the next feature id.
        ev, nev: event rows and their count; nis_out, nnis: NIS of matched samples.
        rec_*: ``(N,)`` per-sample record: r̂ and S of the matched (else nearest) candidate,
            the matched feature id (−1 none), its NIS, the range σ used (at that candidate's
            r̂; without a candidate at the measured range).
        counts: ``(N_COUNTS,)`` accumulated counters.
    """
    N = ranges.shape[0]
    C = alive.shape[0]
    l_m = geom[0]
    e_m = geom[1]
    r0 = geom[2]
    phi0 = geom[3]
    g2 = fpar[0]
    qv = fpar[1]
    qw = fpar[2]
    merge_m = fpar[3]
    max_sphi = fpar[4]
    split_window = fpar[5]
    sdir = fpar[6]
    boot_gap = fpar[7]
    ray_min_sin = fpar[8]
    smin = fpar[9]
    grow_t2 = fpar[10]
    turn2 = fpar[11]
    rmin = fpar[12]
    rmax = fpar[13]
    nb = ipar[0]
    split_misses = ipar[1]
    nmax = ipar[2]
    gm = ipar[3]

    m = np.zeros(7)
    tmp = np.zeros(2)
    bear = np.zeros(2)
    beam = np.zeros(2)
    rj = np.zeros(3)
    trunc = np.zeros(2)
    hx = np.zeros(2)
    beam2 = np.zeros(2)
    # bootstrap buffer (current base_link frame)
    bpx = np.zeros(nmax)
    bpy = np.zeros(nmax)
    box = np.zeros(nmax)
    boy = np.zeros(nmax)
    bal = np.zeros(nmax)
    bsg = np.zeros(nmax)
    bcf = np.zeros((nmax, 3))
    nbuf = 0
    # growth buffer (ours): samples beyond one growing feature's end, held until the growth
    # test has seen gm of them (current base_link frame, moved like the bootstrap window)
    gcap = max(gm, 1) + 1
    gj = -1
    gfid = -1
    ng = 0
    gox = np.zeros(gcap)
    goy = np.zeros(gcap)
    gal = np.zeros(gcap)
    gr = np.zeros(gcap)
    gR = np.zeros(gcap)
    gk = np.zeros(gcap, dtype=np.int64)
    gnis = np.zeros(gcap)
    gcf = np.zeros((gcap, 3))
    # the owner's line with every held sample applied: the next growth sample is gated against
    # it, so holding does not stop a young feature's growth early
    gX = np.zeros((1, 2))
    gP = np.zeros((1, 2, 2))
    fx = np.zeros(2)
    fP = np.zeros((2, 2))
    cand = np.zeros(C, dtype=np.int64)
    cand_nis = np.zeros(C)
    cand_nu = np.zeros(C)
    cand_S = np.zeros(C)
    cand_h = np.zeros((C, 2))
    cand_rhat = np.zeros(C)
    cand_R = np.zeros(C)
    cand_g = np.ones(C)
    vis_now = np.zeros(C, dtype=np.int8)

    top = 0  # slots [top, C) are unused: the loops stop at top
    for j in range(C):
        if alive[j] != 0:
            top = j + 1
    for j in range(C):
        st[j, S_VIS] = -1
        st[j, S_GROW] = 0
        st[j, S_AT_START] = 0
        st[j, S_NMATCH] = 0
        st[j, S_MISS] = 0
        st[j, S_LAST_EV] = -1

    for k in range(N):
        counts[C_TOTAL] += 1
        # ---- 1. prediction over dt[k] (eq. 2–12), also of the rays and the bootstrap buffer
        dtk = dt[k]
        if dtk != 0.0:
            motion(v[k], w[k], dtk, m)
            for j in range(top):
                if alive[j] != 1:
                    continue
                predict_line_cov(X[j], P[j], m, dtk, qv, qw, True)
                predict_line_cov(RAY[j, 0], RP[j, 0], m, dtk, qv, qw, True)
                predict_line_cov(RAY[j, 1], RP[j, 1], m, dtk, qv, qw, True)
                if st[j, S_NMATCH] > 0:
                    predict_line_mean(LM[j], m)
                if st[j, S_MISS] > 0:
                    predict_line_mean(MS[j], m)
            cth = math.cos(m[2])
            sth = math.sin(m[2])
            for i in range(nbuf):
                # p_new = R(Δθ)ᵀ (p_old − Δ)
                qx = bpx[i] - m[0]
                qy = bpy[i] - m[1]
                bpx[i] = cth * qx + sth * qy
                bpy[i] = -sth * qx + cth * qy
                qx = box[i] - m[0]
                qy = boy[i] - m[1]
                box[i] = cth * qx + sth * qy
                boy[i] = -sth * qx + cth * qy
                bal[i] -= m[2]
            if ng > 0:
                predict_line_cov(gX[0], gP[0], m, dtk, qv, qw, True)
            for i in range(ng):
                qx = gox[i] - m[0]
                qy = goy[i] - m[1]
                gox[i] = cth * qx + sth * qy
                goy[i] = -sth * qx + cth * qy
                gal[i] -= m[2]

        # ---- 2. this sample's beam (eq. 15–19)
        th = theta_h[k]
        alpha = th + theta_p[k]
        beta = th + phi0
        ox = l_m - r0 * math.cos(beta)
        oy = e_m - r0 * math.sin(beta)
        ux = math.cos(alpha)
        uy = math.sin(alpha)
        beam_line(ox, oy, alpha, beam)

        # ---- 3. visibility (eq. 40–41) and its transitions
        for j in range(top):
            vis_now[j] = 0
            if alive[j] != 1:
                continue
            if k == 0:
                # orient the rays: "start" is the end point the sweep reaches first
                if _endpoint_bearings(X, RAY, j, ox, oy, ux, uy, tmp, bear):
                    if wrap(bear[1] - bear[0]) * sdir < 0.0:
                        for q in range(2):
                            t0 = RAY[j, 0, q]
                            RAY[j, 0, q] = RAY[j, 1, q]
                            RAY[j, 1, q] = t0
                            for q2 in range(2):
                                t1 = RP[j, 0, q, q2]
                                RP[j, 0, q, q2] = RP[j, 1, q, q2]
                                RP[j, 1, q, q2] = t1
            if not _endpoint_bearings(X, RAY, j, ox, oy, ux, uy, tmp, bear):
                continue
            d0 = bear[0] * sdir
            d1 = bear[1] * sdir
            vis = d0 <= 1e-9 and d1 >= -1e-9 and d1 - d0 < math.pi  # (1e-9: rounding)
            if vis and range_and_jacobian(X[j, 0], X[j, 1], ox, oy, alpha, rj):
                vis_now[j] = 1
            prev = st[j, S_VIS]
            if prev == 1 and vis_now[j] == 0 and d1 < 0.0:
                # the beam has just passed the end point
                if st[j, S_MISS] == 0 and st[j, S_NMATCH] > 0:
                    st[j, S_GROW] = 1  # grow candidate
                elif st[j, S_MISS] > 0:
                    if st[j, S_AT_START] == 1:
                        alive[j] = 2  # eroded from the start all the way to the end
                        _event(ev, nev, st, j, OP_DELETE, k, fid[j], -1, R_ERODED_AWAY)
                        continue
                    # erode at the end point: back to the last match (or the first miss)
                    src = LM if st[j, S_NMATCH] > 0 else MS
                    RAY[j, 1, 0] = src[j, 0]
                    RAY[j, 1, 1] = src[j, 1]
                    _set22(RP[j, 1], 0.0, 0.0, 0.0)
                    _event(ev, nev, st, j, OP_ERODE, k, fid[j], -1, R_ERODE_END)
                st[j, S_MISS] = 0
            elif prev == 0 and vis_now[j] == 1:
                st[j, S_AT_START] = 1  # the beam has just passed the start point
                st[j, S_GROW] = 0
            st[j, S_VIS] = vis_now[j]

        rec_fid[k] = -1
        rec_rhat[k] = np.nan
        rec_S[k] = np.nan
        rec_nis[k] = np.nan
        rec_sig[k] = np.nan
        if not valid[k]:
            # no evidence for or against anything: the bootstrap window stays open across a
            # dropout, unless the beam has moved more than boot_gap past its newest sample
            counts[C_INVALID] += 1
            if nbuf > 0 and abs(wrap(alpha - bal[nbuf - 1])) > boot_gap:
                nbuf = 0
            continue

        # ---- 4. gate against visible and growing features (eq. 20–27)
        r = ranges[k]
        c0 = sig_coef[k, 0]
        c1 = sig_coef[k, 1]
        c2 = sig_coef[k, 2]
        ncand = 0
        npass = 0
        best = -1
        best_abs = np.inf
        near = -1
        near_nis = np.inf
        for j in range(top):
            if alive[j] != 1 or (vis_now[j] == 0 and st[j, S_GROW] == 0):
                continue
            held = j == gj and ng > 0 and vis_now[j] == 0
            xr = gX[0, 0] if held else X[j, 0]
            xp = gX[0, 1] if held else X[j, 1]
            Pj = gP[0] if held else P[j]
            if not range_and_jacobian(xr, xp, ox, oy, alpha, rj):
                if st[j, S_GROW] == 1:
                    st[j, S_GROW] = 0
                continue
            sr = range_sigma_at(c0, c1, c2, rj[0], smin)  # σ_r at the predicted range
            span_truncation(rj[0], sr, rmin, rmax, trunc)  # the span's cut: m, g
            R = sr * sr / trunc[1]
            S = (rj[1] * rj[1] * Pj[0, 0] + 2.0 * rj[1] * rj[2] * Pj[0, 1]
                 + rj[2] * rj[2] * Pj[1, 1] + R)  # eq. 22
            nu_t = r - rj[0] - trunc[0]  # eq. 21 (against the truncated mean r̂ + m)
            nu = nu_t / trunc[1]  # the pseudo-measurement's innovation
            nis = nu * nu / S
            cand[ncand] = j
            cand_nis[ncand] = nis
            cand_nu[ncand] = nu
            cand_S[ncand] = S
            cand_h[ncand, 0] = rj[1]
            cand_h[ncand, 1] = rj[2]
            cand_rhat[ncand] = rj[0] + trunc[0]
            cand_R[ncand] = R
            cand_g[ncand] = trunc[1]
            if nis < near_nis:
                near_nis = nis
                near = ncand
            if nis <= g2:  # eq. 27
                npass += 1
                # several matches: the smallest innovation wins, taken against the beam's
                # intersection range (which surface the beam met is geometry: the span's cut
                # changes the reading's distribution, and would let a far, wide candidate
                # whose shifted mean comes near the reading win it)
                if abs(r - rj[0]) < best_abs:
                    best_abs = abs(r - rj[0])
                    best = ncand
            ncand += 1

        # ---- 5. per-feature consequences of a failed gate
        turn_R = -1.0  # > 0: this sample stops the held growth near its line (a turn, not a jump)
        for c in range(ncand):
            if cand_nis[c] <= g2:
                continue
            j = cand[c]
            counts[C_GATE_REJ_PAIRS] += 1
            if vis_now[j] == 0:
                st[j, S_GROW] = 0  # growth stops at the first failure
                if j == gj and ng > 0 and cand_nis[c] <= turn2:
                    turn_R = cand_R[c]
                continue
            if st[j, S_AT_START] == 1:
                # erode at the start point: the start moves to this beam (unless the beam is
                # nearly parallel to the line: then the start stays)
                if abs(math.sin(beam[1] - X[j, 1])) >= ray_min_sin:
                    RAY[j, 0, 0] = beam[0]
                    RAY[j, 0, 1] = beam[1]
                    _set22(RP[j, 0], 0.0, 0.0, 0.0)
                    _event(ev, nev, st, j, OP_ERODE, k, fid[j], -1, R_ERODE_START)
                st[j, S_MISS] += 1
                continue
            if st[j, S_MISS] == 0:
                MS[j, 0] = beam[0]
                MS[j, 1] = beam[1]
            st[j, S_MISS] += 1
            if st[j, S_NMATCH] > 0 and st[j, S_MISS] >= split_misses:
                # far enough from the end point? (|angle to it| > n δθ_p)
                if _endpoint_bearings(X, RAY, j, ox, oy, ux, uy, tmp, bear) \
                        and bear[1] * sdir > split_window:
                    b = _free_slot(alive)
                    if b < 0:
                        counts[C_NO_SLOT] += 1
                        continue
                    alive[b] = 1
                    top = max(top, b + 1)
                    fid[b] = next_id[0]
                    next_id[0] += 1
                    X[b, 0] = X[j, 0]
                    X[b, 1] = X[j, 1]
                    _copy22(P[j], P[b])
                    nupd[b] = nupd[j]
                    RAY[b, 1, 0] = RAY[j, 1, 0]
                    RAY[b, 1, 1] = RAY[j, 1, 1]
                    _copy22(RP[j, 1], RP[b, 1])
                    RAY[b, 0, 0] = beam[0]
                    RAY[b, 0, 1] = beam[1]
                    _set22(RP[b, 0], 0.0, 0.0, 0.0)
                    RAY[j, 1, 0] = LM[j, 0]
                    RAY[j, 1, 1] = LM[j, 1]
                    _set22(RP[j, 1], 0.0, 0.0, 0.0)
                    st[b, S_VIS] = 1
                    st[b, S_GROW] = 0
                    st[b, S_AT_START] = 1
                    st[b, S_NMATCH] = 0
                    st[b, S_MISS] = 0
                    st[b, S_LAST_EV] = -1
                    st[j, S_VIS] = 0
                    st[j, S_MISS] = 0
                    st[j, S_GROW] = 0
                    _event(ev, nev, st, j, OP_SPLIT, k, fid[j], fid[b], R_SPLIT)
                    st[b, S_LAST_EV] = st[j, S_LAST_EV]

        # ---- 5b. growth ended (the feature failed its gate, became visible, went): decide on
        # the buffered samples with the ones there are, and with the sample that stopped it
        # when it failed near the line: past a convex corner the next face's first samples
        # pass the gate and the one after fails it by a little, and the turn they show
        # together is the evidence the held ones alone are too few to give (it is not applied)
        if gj >= 0 and (alive[gj] != 1 or fid[gj] != gfid or st[gj, S_GROW] == 0):
            n_test = ng
            if turn_R > 0.0:
                gox[ng] = ox
                goy[ng] = oy
                gal[ng] = alpha
                gr[ng] = ranges[k]
                gR[ng] = turn_R
                n_test = ng + 1
            if alive[gj] == 1 and fid[gj] == gfid and \
                    _grow_test(X, P, RAY, gj, gox, goy, gal, gr, gR, n_test, tmp) <= grow_t2:
                _grow_commit(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis, gj,
                             gox, goy, gal, gr, gR, gcf, gk, gnis, ng, ng, smin, rmin, rmax,
                             ray_min_sin, rj,
                             tmp)
            else:
                nbuf = _grow_refuse(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis,
                                    alive, gj, gfid, gox, goy, gal, gr, gR, gcf, gk, gnis, ng,
                                    n_test, smin, rmin, rmax, ray_min_sin, rj, tmp, beam2,
                                    rec_fid, counts,
                                    bpx, bpy, box, boy, bal, bcf, nbuf, nmax)
            ng = 0
            gj = -1

        if near >= 0:
            rec_rhat[k] = cand_rhat[near]
            rec_S[k] = cand_S[near] * cand_g[near] * cand_g[near]
            rec_nis[k] = cand_nis[near]
            rec_sig[k] = math.sqrt(cand_R[near])
        else:
            rec_sig[k] = range_sigma_at(c0, c1, c2, r, smin)

        if best < 0:
            # ---- 6a. unmatched: the bootstrap window (eq. 31–39, §4 add)
            counts[C_UNMATCHED] += 1
            if ncand > 0:
                counts[C_GATE_REJ_SAMPLES] += 1
            if nbuf > 0 and abs(wrap(alpha - bal[nbuf - 1])) > boot_gap:
                nbuf = 0
            if nbuf == nmax:
                for i in range(nmax - 1):
                    bpx[i] = bpx[i + 1]
                    bpy[i] = bpy[i + 1]
                    box[i] = box[i + 1]
                    boy[i] = boy[i + 1]
                    bal[i] = bal[i + 1]
                    for q in range(3):
                        bcf[i, q] = bcf[i + 1, q]
                nbuf = nmax - 1
            bpx[nbuf] = ox + r * ux
            bpy[nbuf] = oy + r * uy
            box[nbuf] = ox
            boy[nbuf] = oy
            bal[nbuf] = alpha
            bcf[nbuf, 0] = c0
            bcf[nbuf, 1] = c1
            bcf[nbuf, 2] = c2
            nbuf += 1
            if nbuf >= nb:
                # at least n samples that fit one line (χ² test), and enough of them for
                # σ_φ ≤ the bound (or the most the window holds). Fitted with σ at the measured
                # ranges, then again with σ at the ranges that fit predicts (not correlated
                # with each sample's noise)
                for i in range(nbuf):
                    rm = math.hypot(bpx[i] - box[i], bpy[i] - boy[i])
                    bsg[i] = range_sigma_at(bcf[i, 0], bcf[i, 1], bcf[i, 2], rm, smin)
                chi2 = bootstrap_fit(bpx, bpy, box, boy, bal, bsg, nbuf, ox, oy, fx, fP)
                if chi2 < np.inf:
                    bootstrap_resigma(bpx, bpy, box, boy, bal, bcf, nbuf, fx[0], fx[1], smin, bsg)
                    chi2 = bootstrap_fit(bpx, bpy, box, boy, bal, bsg, nbuf, ox, oy, fx, fP)
                if chi2 > chi2_tab[nbuf]:
                    if chi2 < np.inf:
                        counts[C_BOOT_REJECTED] += 1
                    for i in range(nbuf - 1):
                        bpx[i] = bpx[i + 1]
                        bpy[i] = bpy[i + 1]
                        box[i] = box[i + 1]
                        boy[i] = boy[i + 1]
                        bal[i] = bal[i + 1]
                        for q in range(3):
                            bcf[i, q] = bcf[i + 1, q]
                    nbuf -= 1
                elif math.sqrt(fP[1, 1]) <= max_sphi or nbuf == nmax:
                    b = _free_slot(alive)
                    if b < 0:
                        counts[C_NO_SLOT] += 1
                    else:
                        alive[b] = 1
                        top = max(top, b + 1)
                        fid[b] = next_id[0]
                        next_id[0] += 1
                        X[b, 0] = fx[0]
                        X[b, 1] = fx[1]
                        _copy22(fP, P[b])
                        nupd[b] = nbuf
                        beam_line(box[0], boy[0], bal[0], tmp)
                        RAY[b, 0, 0] = tmp[0]
                        RAY[b, 0, 1] = tmp[1]
                        RAY[b, 1, 0] = beam[0]
                        RAY[b, 1, 1] = beam[1]
                        _set22(RP[b, 0], 0.0, 0.0, 0.0)
                        _set22(RP[b, 1], 0.0, 0.0, 0.0)
                        LM[b, 0] = beam[0]
                        LM[b, 1] = beam[1]
                        st[b, S_VIS] = 0
                        st[b, S_GROW] = 1
                        st[b, S_AT_START] = 0
                        st[b, S_NMATCH] = nbuf
                        st[b, S_MISS] = 0
                        st[b, S_LAST_EV] = -1
                        _event(ev, nev, st, b, OP_ADD, k, fid[b], -1, R_BOOTSTRAP)
                        ev[nev[0] - 1, 5] = nbuf
                        counts[C_BOOT_USED] += nbuf
                        nbuf = 0
            continue

        # ---- 6b. matched: update the winner (eq. 28–30, Joseph form)
        nbuf = 0
        counts[C_MATCHED] += 1
        j = cand[best]
        S = cand_S[best]
        R = cand_R[best]
        nu = cand_nu[best]
        h0 = cand_h[best, 0]
        h1 = cand_h[best, 1]
        nis_out[nnis[0]] = cand_nis[best]
        nnis[0] += 1
        rec_fid[k] = fid[j]
        rec_rhat[k] = cand_rhat[best]
        rec_S[k] = S * cand_g[best] * cand_g[best]
        rec_nis[k] = cand_nis[best]
        rec_sig[k] = math.sqrt(R)
        if vis_now[j] == 0 and gm > 0:
            # growth beyond the end point (ours): held until the growth test has seen gm
            # samples, so that the first samples of the next face past a convex corner (which
            # pass the gate of the grazing extension: the paper's ridge overshoot) do not turn
            # the line; the oldest is applied once the last gm show no turn at the end point
            nnis[0] -= 1
            if gj >= 0 and gj != j:
                if alive[gj] == 1 and fid[gj] == gfid and \
                        _grow_test(X, P, RAY, gj, gox, goy, gal, gr, gR, ng, tmp) <= grow_t2:
                    _grow_commit(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis, gj,
                                 gox, goy, gal, gr, gR, gcf, gk, gnis, ng, ng, smin, rmin, rmax,
                                 ray_min_sin,
                                 rj, tmp)
                else:
                    nbuf = _grow_refuse(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out,
                                        nnis, alive, gj, gfid, gox, goy, gal, gr, gR, gcf, gk,
                                        gnis, ng, ng, smin, rmin, rmax, ray_min_sin, rj, tmp, beam2,
                                        rec_fid, counts, bpx, bpy, box, boy, bal, bcf, 0, nmax)
                    nbuf = 0  # this sample matched: the window restarts after it
                ng = 0
            if ng == 0:
                gX[0, 0] = X[j, 0]
                gX[0, 1] = X[j, 1]
                _copy22(P[j], gP[0])
            ekf_update(gX, gP, 0, nu, h0, h1, R)
            gj = j
            gfid = fid[j]
            gox[ng] = ox
            goy[ng] = oy
            gal[ng] = alpha
            gr[ng] = r
            gR[ng] = R
            gk[ng] = k
            gnis[ng] = cand_nis[best]
            gcf[ng, 0] = c0
            gcf[ng, 1] = c1
            gcf[ng, 2] = c2
            ng += 1
            if ng >= gm:
                if _grow_test(X, P, RAY, j, gox, goy, gal, gr, gR, ng, tmp) > grow_t2:
                    # the line turns at or before the end point: the samples past the turn are
                    # another surface's
                    nbuf = _grow_refuse(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out,
                                        nnis, alive, j, fid[j], gox, goy, gal, gr, gR, gcf, gk,
                                        gnis, ng, ng, smin, rmin, rmax, ray_min_sin, rj, tmp, beam2,
                                        rec_fid, counts, bpx, bpy, box, boy, bal, bcf, 0, nmax)
                    ng = 0
                    gj = -1
                    st[j, S_GROW] = 0
                else:
                    ng = _grow_commit(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out,
                                      nnis, j, gox, goy, gal, gr, gR, gcf, gk, gnis, ng,
                                      ng - gm + 1, smin, rmin, rmax, ray_min_sin, rj, tmp)
            continue
        ekf_update(X, P, j, nu, h0, h1, R)  # eq. 28–30
        nupd[j] += 1
        st[j, S_NMATCH] += 1
        st[j, S_MISS] = 0
        st[j, S_AT_START] = 0
        if abs(math.sin(beam[1] - X[j, 1])) >= ray_min_sin:
            LM[j, 0] = beam[0]  # the last matched beam that makes a usable end ray
            LM[j, 1] = beam[1]
        if vis_now[j] == 0 and abs(math.sin(beam[1] - X[j, 1])) >= ray_min_sin:
            # grow from the end point: the end ray moves to this beam (not to a beam nearly
            # parallel to the line, whose intersection with it is ill-conditioned: the end
            # point stays at the last good one)
            RAY[j, 1, 0] = beam[0]
            RAY[j, 1, 1] = beam[1]
            _set22(RP[j, 1], 0.0, 0.0, 0.0)
            _event(ev, nev, st, j, OP_GROW, k, fid[j], -1, R_GROW_END)

        # ---- 7. merge: the sample also matched other features (§4 merge)
        if npass > 1:
            for c in range(ncand):
                if c == best or cand_nis[c] > g2:
                    continue
                j2 = cand[c]
                if alive[j2] != 1 or alive[j] != 1:
                    continue
                # overlap in ρ and φ within their variances, tested jointly:
                # Δᵀ (P₁ + P₂)⁻¹ Δ ≤ m² (ρ and φ of a segment far from its foot point are
                # strongly correlated, which a per-component test would ignore)
                d0 = X[j2, 0] - X[j, 0]
                d1 = wrap(X[j2, 1] - X[j, 1])
                s00 = P[j, 0, 0] + P[j2, 0, 0]
                s01 = P[j, 0, 1] + P[j2, 0, 1]
                s11 = P[j, 1, 1] + P[j2, 1, 1]
                ds = s00 * s11 - s01 * s01
                if not ds > 0.0:
                    continue
                if (s11 * d0 * d0 - 2.0 * s01 * d0 * d1 + s00 * d1 * d1) / ds > merge_m * merge_m:
                    continue
                # survivor: the better established feature
                keep = j if nupd[j] >= nupd[j2] else j2
                gone = j2 if keep == j else j
                _merge(X, P, RAY, RP, keep, gone, ox, oy, ux, uy, sdir, tmp, hx)
                nupd[keep] = max(nupd[keep], nupd[gone])  # (not the sum: they may share it)
                st[keep, S_NMATCH] += st[gone, S_NMATCH]
                st[keep, S_MISS] = 0
                st[keep, S_AT_START] = 0
                st[keep, S_GROW] = 0
                st[keep, S_VIS] = 1
                LM[keep, 0] = beam[0]
                LM[keep, 1] = beam[1]
                alive[gone] = 2
                _event(ev, nev, st, keep, OP_MERGE, k, fid[keep], fid[gone], R_MERGE)
                j = keep
    # the scan ends: decide on a growth still held
    if gj >= 0:
        if alive[gj] == 1 and fid[gj] == gfid and \
                _grow_test(X, P, RAY, gj, gox, goy, gal, gr, gR, ng, tmp) <= grow_t2:
            _grow_commit(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis, gj, gox,
                         goy, gal, gr, gR, gcf, gk, gnis, ng, ng, smin, rmin, rmax, ray_min_sin,
                         rj, tmp)
        else:
            nbuf = _grow_refuse(X, P, RAY, RP, LM, st, nupd, fid, ev, nev, nis_out, nnis, alive,
                                gj, gfid, gox, goy, gal, gr, gR, gcf, gk, gnis, ng, ng, smin,
                                rmin, rmax, ray_min_sin, rj, tmp, beam2, rec_fid, counts, bpx,
                                bpy, box, boy,
                                bal, bcf, nbuf, nmax)
    return nbuf


@njit(cache=True)
def _merge(X, P, RAY, RP, a, b, ox, oy, ux, uy, sdir, tmp, hx):
    """The line of features a and b fused into a by covariance intersection, P⁻¹ = ω Pa⁻¹ +
    (1 − ω) Pb⁻¹, x = P (ω Pa⁻¹ xa + (1 − ω) Pb⁻¹ xb), ω minimising det P (51 steps): consistent
    whatever their correlation. (The paper's variance weighting, ω = 1 for both, counts twice
    what they share: the children of a split start as one estimate, and each split / merge
    pair behind an occluder halved the covariance without a sample.) Its end points: the two
    of the four bounding rays that lie outermost on the fused line in the sweep direction."""
    xb1 = X[a, 1] + wrap(X[b, 1] - X[a, 1])
    da = P[a, 0, 0] * P[a, 1, 1] - P[a, 0, 1] * P[a, 0, 1]
    db = P[b, 0, 0] * P[b, 1, 1] - P[b, 0, 1] * P[b, 0, 1]
    if not (da > 0.0 and db > 0.0):
        return
    ia00 = P[a, 1, 1] / da
    ia01 = -P[a, 0, 1] / da
    ia11 = P[a, 0, 0] / da
    ib00 = P[b, 1, 1] / db
    ib01 = -P[b, 0, 1] / db
    ib11 = P[b, 0, 0] / db
    best = -1.0
    om = 1.0
    for q in range(51):
        wq = q / 50.0
        c00 = wq * ia00 + (1.0 - wq) * ib00
        c01 = wq * ia01 + (1.0 - wq) * ib01
        c11 = wq * ia11 + (1.0 - wq) * ib11
        dq = c00 * c11 - c01 * c01
        if dq > best:
            best = dq
            om = wq
    if not best > 0.0:
        return
    ia00 *= om
    ia01 *= om
    ia11 *= om
    ib00 *= 1.0 - om
    ib01 *= 1.0 - om
    ib11 *= 1.0 - om
    i00 = ia00 + ib00
    i01 = ia01 + ib01
    i11 = ia11 + ib11
    y0 = ia00 * X[a, 0] + ia01 * X[a, 1] + ib00 * X[b, 0] + ib01 * xb1
    y1 = ia01 * X[a, 0] + ia11 * X[a, 1] + ib01 * X[b, 0] + ib11 * xb1
    di = i00 * i11 - i01 * i01
    p00 = i11 / di
    p01 = -i01 / di
    p11 = i00 / di
    rho = p00 * y0 + p01 * y1
    phi = p01 * y0 + p11 * y1
    if rho < 0.0:
        rho = -rho
        phi += math.pi
        p01 = -p01
    X[a, 0] = rho
    X[a, 1] = wrap(phi)
    P[a, 0, 0] = p00
    P[a, 0, 1] = p01
    P[a, 1, 0] = p01
    P[a, 1, 1] = p11
    # bounding rays: outermost of the four, by bearing from O_p relative to the beam
    lo = np.inf
    hi = -np.inf
    lo_f = a
    lo_s = 0
    hi_f = a
    hi_s = 1
    for q in range(4):
        f = a if q < 2 else b
        s = q % 2
        if not intersect(X[a, 0], X[a, 1], RAY[f, s, 0], RAY[f, s, 1], tmp):
            continue
        dx = tmp[0] - ox
        dy = tmp[1] - oy
        d = math.atan2(ux * dy - uy * dx, ux * dx + uy * dy) * sdir
        if d < lo:
            lo = d
            lo_f = f
            lo_s = s
        if d > hi:
            hi = d
            hi_f = f
            hi_s = s
    r00 = RAY[lo_f, lo_s, 0]
    r01 = RAY[lo_f, lo_s, 1]
    c00 = RP[lo_f, lo_s, 0, 0]
    c01 = RP[lo_f, lo_s, 0, 1]
    c11 = RP[lo_f, lo_s, 1, 1]
    r10 = RAY[hi_f, hi_s, 0]
    r11 = RAY[hi_f, hi_s, 1]
    e00 = RP[hi_f, hi_s, 0, 0]
    e01 = RP[hi_f, hi_s, 0, 1]
    e11 = RP[hi_f, hi_s, 1, 1]
    RAY[a, 0, 0] = r00
    RAY[a, 0, 1] = r01
    _set22(RP[a, 0], c00, c01, c11)
    RAY[a, 1, 0] = r10
    RAY[a, 1, 1] = r11
    _set22(RP[a, 1], e00, e01, e11)


@njit(cache=True)
def _set22(M, m00, m01, m11):
    M[0, 0] = m00
    M[0, 1] = m01
    M[1, 0] = m01
    M[1, 1] = m11


@njit(cache=True)
def _copy22(src, dst):
    dst[0, 0] = src[0, 0]
    dst[0, 1] = src[0, 1]
    dst[1, 0] = src[1, 0]
    dst[1, 1] = src[1, 1]


@njit(cache=True)
def predict_all(alive, X, P, RAY, RP, v, w, dt, qv, qw):
    """Eq. 6–12 for every live feature and its bounding rays over ``dt`` (motion between scans)."""
    m = np.zeros(7)
    motion(v, w, dt, m)
    for j in range(alive.shape[0]):
        if alive[j] != 1:
            continue
        predict_line_cov(X[j], P[j], m, dt, qv, qw, True)
        predict_line_cov(RAY[j, 0], RP[j, 0], m, dt, qv, qw, True)
        predict_line_cov(RAY[j, 1], RP[j, 1], m, dt, qv, qw, True)
