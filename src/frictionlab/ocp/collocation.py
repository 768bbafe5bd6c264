"""Direct Radau collocation of the bound: scaled states, piecewise-linear or held torque, quadrature cost.

Each of N intervals of length h_k carries the scaled state ξ = x/S at its d Radau points τ_j in
(0, 1] (the last one is the interval's end state, so continuity is built in). The torque is
continuous and piecewise linear between the N + 1 grid nodes, or, with a hold period, constant
over each hold block. Piecewise linear, the bounds |u| <= u_max at the nodes hold everywhere,
|u_{k+1} − u_k| <= rate·h is exactly |du/dt| <= rate, and the torques of a mesh are a subset of
those of its halving, so N vs 2N compares two approximations of one continuous-time problem
(with a torque held per interval instead, refining the mesh would change the problem: its optimum
is the floor of a 20 ms staircase and falls with h even where exact tracking is feasible).
The collocation equations Σ_r C_rj ξ_r = h_k f(Sξ_j, u)/S make the state polynomial satisfy
the smoothed ODE at each point, and the cost is the Radau quadrature of (x_r − x)² over every
interval, so the error between grid points counts (a cost sampled at the interval ends alone
lets the optimiser hide error between them).
"""

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from ..model.plant import Plant
from ..model.reference import Reference, reference_function
from .problem import BoundOptions, control_blocks, smooth_plant_rhs

NX = 3


def radau_coefficients(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Radau IIA points τ (τ_0 = 0 plus d points in (0, 1]), derivative matrix C ((d+1)×(d+1)):
    C[r, j] = L_r'(τ_j), and quadrature weights B (d) over [0, 1] for the d points."""
    tau = np.r_[0.0, ca.collocation_points(d, "radau")]
    C = np.zeros((d + 1, d + 1))
    B = np.zeros(d + 1)
    for r in range(d + 1):
        coeff = np.array([1.0])
        for s in range(d + 1):
            if s != r:
                coeff = np.convolve(coeff, [1.0, -tau[s]]) / (tau[r] - tau[s])
        poly = np.poly1d(coeff)
        dpoly = np.polyder(poly)
        C[r] = [dpoly(tj) for tj in tau]
        B[r] = np.polyint(poly)(1.0)
    return tau, C, B[1:]


@dataclass(frozen=True)
class Mesh:
    """Mesh of N intervals over [0, t_end] (uniform, or at the ``nodes`` given), d Radau points
    each. Torque: linear between the N + 1 nodes (``linear``, M = N + 1 values), or held over
    ``per`` intervals of a uniform mesh (M = N/per values)."""

    t_end: float
    N: int
    d: int
    per: int
    linear: bool = False
    nodes: tuple | None = None  # the N + 1 grid times of a non-uniform mesh (None: uniform)

    @property
    def h(self) -> float:
        """Mean interval length [s]."""
        return self.t_end / self.N

    def widths(self) -> np.ndarray:
        """The N interval lengths [s]."""
        return np.diff(self.grid())

    @property
    def M(self) -> int:
        return self.N + 1 if self.linear else self.N // self.per

    def rate_steps(self) -> np.ndarray:
        """Times between successive torque values (M − 1), over which |Δu| <= rate·step [s]."""
        return self.widths() if self.linear else np.full(self.M - 1, self.h * self.per)

    @property
    def tau(self) -> np.ndarray:
        return radau_coefficients(self.d)[0]

    def grid(self) -> np.ndarray:
        """Interval boundaries, N + 1 times [s]."""
        if self.nodes is not None:
            return np.asarray(self.nodes, float)
        return np.linspace(0.0, self.t_end, self.N + 1)

    def points(self) -> np.ndarray:
        """Collocation times, interval-major, shape (N·d,) [s]."""
        return (self.grid()[:-1, None] + self.widths()[:, None] * self.tau[None, 1:]).ravel()

    def control_grid(self) -> np.ndarray:
        """Linear torque: the M node times; held torque: the M + 1 times at which it changes [s]."""
        return self.grid() if self.linear else np.linspace(0.0, self.t_end, self.M + 1)


def make_mesh(opts: BoundOptions, t_end: float, ref: Reference | None = None, plant: Plant | None = None) -> Mesh:
    """The mesh of ``opts``: uniform, or (``opts.refine`` > 1, needs ``ref`` and ``plant``) with
    intervals ``refine`` times shorter wherever |ẋ_r| < ``opts.refine_speed`` (default 3·vs)."""
    M, per = control_blocks(opts, t_end)
    mesh = Mesh(t_end=float(t_end), N=M * per, d=opts.degree, per=per, linear=opts.hold is None)
    if opts.refine == 1 or ref is None or not mesh.linear:
        return mesh
    v_low = opts.refine_speed if opts.refine_speed is not None else 3 * plant.friction.vs
    return replace(mesh, nodes=tuple(low_speed_nodes(ref, t_end, mesh.N, opts.refine, v_low)))


def low_speed_nodes(ref: Reference, t_end: float, N: int, factor: float, v_low: float) -> np.ndarray:
    """N + 1 grid times equidistributing the density ``factor`` where |ẋ_r| < v_low and 1 elsewhere.

    Stick, breakaway and reversal happen at low speed, where friction changes on the presliding
    time scale (√(m/σ0) ≈ 3 ms on the paper's axis); at speed the bristles sit at their steady
    state and the solution is smooth, so the intervals there can be longer."""
    ts = np.linspace(0.0, t_end, 50 * N + 1)
    rho = np.where(np.abs(sample_reference(ref, ts)["vr"]) < v_low, float(factor), 1.0)
    cum = np.r_[0.0, np.cumsum(0.5 * (rho[1:] + rho[:-1]) * np.diff(ts))]
    nodes = np.interp(np.linspace(0.0, cum[-1], N + 1), cum, ts)
    nodes[0], nodes[-1] = 0.0, t_end
    return nodes


def mesh_sequence(opts: BoundOptions, t_end: float, ref: Reference, plant: Plant) -> list[Mesh]:
    """The meshes of a sequenced solve, coarsest first: N/2^k intervals, then each halved, ending
    with N (k = opts.sequence; a held torque is solved on its one uniform mesh)."""
    k = opts.sequence if opts.hold is None else 0
    meshes = [make_mesh(replace(opts, N=opts.N // 2**k, sequence=0), t_end, ref, plant)]
    for _ in range(k):
        meshes.append(bisect(meshes[-1]))
    return meshes


def bisect(mesh: Mesh) -> Mesh:
    """The mesh with every interval halved (the 2N mesh of the mesh check, nested in ``mesh``)."""
    g = mesh.grid()
    fine = np.empty(2 * mesh.N + 1)
    fine[0::2], fine[1::2] = g, 0.5 * (g[1:] + g[:-1])
    return replace(mesh, N=2 * mesh.N, per=mesh.per if mesh.linear else 2 * mesh.per,
                   nodes=None if mesh.nodes is None else tuple(fine))


def state_scale(plant: Plant, ref_samples: dict, t_end: float) -> np.ndarray:
    """S = (x_s, v_s, z_s, u_s): the reference's largest position and speed, z_max = Fs/σ0, and the
    larger of the friction level and the reference's inertial torque."""
    xs = max(float(np.max(np.abs(ref_samples["xr"]))), 1e-3)
    vs = max(float(np.max(np.abs(ref_samples["vr"]))), xs / t_end)
    us = max(plant.friction.Fs, plant.m * float(np.max(np.abs(ref_samples["ar"]))), 1e-12)
    return np.array([xs, vs, plant.friction.z_max, us])


def sample_reference(ref: Reference, t: np.ndarray) -> dict:
    """x_r, ẋ_r, ẍ_r at times t (exact, by AD)."""
    f = reference_function(ref).map(t.size)
    xr, vr, ar = (np.asarray(a).ravel() for a in f(t[None, :]))
    return {"xr": xr, "vr": vr, "ar": ar}


@dataclass
class Transcription:
    """The NLP of one (plant, reference, mesh): variables w = [vec(Ξ) (3·d·N); μ (M)] scaled,
    parameters p = [x_r at the collocation points; ε_v]. Limits enter only as bounds, so one NLP
    serves every u_max and rate_max of the same mesh (and warm starts between them)."""

    plant: Plant
    mesh: Mesh
    scale: np.ndarray
    x_init: np.ndarray
    nlp: dict
    n_rate: int
    ref_points: dict

    @property
    def nw(self) -> int:
        return NX * self.mesh.d * self.mesh.N + self.mesh.M

    def params(self, eps_v: float) -> np.ndarray:
        return np.r_[self.ref_points["xr"], eps_v]

    def bounds(self, u_max: float, rate_max: float) -> dict:
        """lbx, ubx, lbg, ubg for the limits (physical units in, scaled bounds out)."""
        m = self.mesh
        nxs = NX * m.d * m.N
        lbx, ubx = np.full(self.nw, -np.inf), np.full(self.nw, np.inf)
        lbx[nxs:], ubx[nxs:] = -u_max / self.scale[3], u_max / self.scale[3]
        ng = NX * m.d * m.N + self.n_rate
        lbg, ubg = np.zeros(ng), np.zeros(ng)
        if self.n_rate:
            du = rate_max * m.rate_steps() / self.scale[3]
            lbg[-self.n_rate:], ubg[-self.n_rate:] = -du, du
        return {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """w from the physical states at the collocation points (3 × N·d) and torques (M)."""
        Xs = np.asarray(X, float) / self.scale[:3, None]
        return np.r_[Xs.ravel(order="F"), np.asarray(U, float) / self.scale[3]]

    def unpack(self, w) -> tuple[np.ndarray, np.ndarray]:
        """Physical states at the collocation points (3 × N·d) and torques (M) from w."""
        w = np.asarray(w, float).ravel()
        nxs = NX * self.mesh.d * self.mesh.N
        X = w[:nxs].reshape((NX, -1), order="F") * self.scale[:3, None]
        return X, w[nxs:] * self.scale[3]

    def nodes(self, X: np.ndarray) -> np.ndarray:
        """States at each interval's start and its d points, shape (3, N, d+1)."""
        m = self.mesh
        pts = X.reshape(NX, m.N, m.d)
        return np.concatenate([self.ends(X)[:, :-1, None], pts], axis=2)

    def torque_ends(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Torque at the start and at the end of each of the N intervals (equal where held)."""
        U = np.asarray(U, float)
        if self.mesh.linear:
            return U[:-1], U[1:]
        held = np.repeat(U, self.mesh.per)
        return held, held

    def interval_torque(self, U: np.ndarray) -> np.ndarray:
        """Mean torque on each of the N intervals."""
        a, b = self.torque_ends(U)
        return 0.5 * (a + b)

    def ends(self, X: np.ndarray) -> np.ndarray:
        """States at the N + 1 interval boundaries (3 × (N+1))."""
        return np.hstack([self.x_init[:, None], X[:, self.mesh.d - 1::self.mesh.d]])


def transcribe(plant: Plant, ref: Reference, opts: BoundOptions, t_end: float, *,
               x_init=(0.0, 0.0, 0.0), rate_limited: bool | None = None, mesh: Mesh | None = None) -> Transcription:
    """Build the collocation NLP for ``opts.N`` intervals over [0, t_end] (the limits are bounds),
    or on ``mesh`` when given."""
    mesh = make_mesh(opts, t_end, ref, plant) if mesh is None else mesh
    d, N = mesh.d, mesh.N
    _, C, B = radau_coefficients(d)
    tp = mesh.points()
    ref_points = sample_reference(ref, tp)
    S = state_scale(plant, ref_points, t_end)
    Sx = ca.DM(S[:3])

    # One interval, scaled: start ξ0, points Ξ (3×d), torque μa at its start and μb at its end,
    # reference r (1×d), smoothing ε.
    tau = mesh.tau
    xi0, Xi = ca.SX.sym("xi0", NX), ca.SX.sym("Xi", NX, d)
    mua, mub, r, eps = ca.SX.sym("mua"), ca.SX.sym("mub"), ca.SX.sym("r", 1, d), ca.SX.sym("eps")
    h = ca.SX.sym("h")
    cols = [xi0] + [Xi[:, j] for j in range(d)]
    res, q = [], 0
    for j in range(1, d + 1):
        dxi = sum(C[k, j] * cols[k] for k in range(d + 1))
        mu = mua + (mub - mua) * tau[j]
        f, _ = smooth_plant_rhs(plant, Sx * cols[j], S[3] * mu, eps)
        res.append(dxi - h * f / Sx)
        q += B[j - 1] * (r[j - 1] - S[0] * cols[j][0]) ** 2
    interval = ca.Function("bound_interval", [xi0, Xi, mua, mub, r, h, eps], [ca.horzcat(*res), h * q],
                           ["xi0", "Xi", "mua", "mub", "r", "h", "eps"], ["res", "q"])

    W = ca.MX.sym("w", NX * d * N + mesh.M)
    P = ca.MX.sym("p", N * d + 1)
    Xall = ca.reshape(W[:NX * d * N], NX, d * N)
    mu_blocks = W[NX * d * N:].T
    if mesh.linear:
        mu_a, mu_b = mu_blocks[0, :N], mu_blocks[0, 1:]
    else:
        mu_a = mu_b = ca.reshape(ca.repmat(mu_blocks, mesh.per, 1), 1, N)
    x_init = np.asarray(x_init, float)
    starts = ca.horzcat(ca.DM(x_init / S[:3]), Xall[:, d - 1:d * N - 1:d]) if N > 1 else ca.DM(x_init / S[:3])
    widths = ca.DM(mesh.widths()).T
    res_all, q_all = interval.map(N)(starts, Xall, mu_a, mu_b, P[:N * d].T, widths, P[N * d])
    g = [ca.vec(res_all)]
    rate = (opts.rate_max != np.inf) if rate_limited is None else rate_limited
    n_rate = 0
    if rate and mesh.M > 1:
        g.append((mu_blocks[1:] - mu_blocks[:-1]).T)
        n_rate = mesh.M - 1
    # Objective: mean square error in units of (1 mrad)², so a 0.01-rad bound is 100, a 0.3-rad one 1e5.
    f = ca.sum2(q_all) / t_end / 1e-6
    nlp = {"x": W, "p": P, "f": f, "g": ca.vertcat(*g)}
    return Transcription(plant=plant, mesh=mesh, scale=S, x_init=x_init, nlp=nlp, n_rate=n_rate,
                         ref_points=ref_points)
