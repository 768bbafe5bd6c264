"""Uncertainty of the output-error estimate: s²(JᵀJ)⁻¹, Student-t intervals, correlation, and
the weakly observed directions of JᵀJ.

J is the Jacobian of the position residuals with respect to the free parameters (in log form)
and each log's initial state, with the continuity of the multiple shooting eliminated. The
elimination is never done by forming the single-shooting sensitivities: the open-loop replay of
a constant-velocity log is unstable on the falling Stribeck branch (dF/dv < 0 grows
perturbations like e^(t·|dF/dv|/m), ~500 1/s on the paper's axis), so those sensitivities
overflow. Instead the parameter block of the inverse of the KKT matrix

    [ JᵀJ  Gᵀ ]
    [ G    0  ]        (J: residuals, G: continuity, both over every node)

is the covariance of the constrained linearised least squares (Bock's generalised inverse),
which equals (J_redᵀJ_red)⁻¹ where the reduced J exists. The noise variance
s² = Σr²/(n − p) comes from the residuals, p counting parameters and initial states.
"""

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import scipy.stats as st

from .fit import FitResult

#: A parameter is identifiable when its 95 % interval is within ±100 % of the estimate.
MAX_REL_HALF_WIDTH = 1.0

PINNED_BY = {
    "m": "an excitation log (reversals: the accelerations the inertia resists)",
    "sigma0": "a presliding log (slow torque ramps below breakaway) and an encoder resolving Fs/sigma0",
    "sigma1": "a presliding log with small sines near the presliding resonance sqrt(sigma0/m)/2pi, "
              "sampled at 10x that frequency",
    "sigma2": "a stribeck log with high constant velocities",
    "Fc": "a stribeck log with constant velocities above vs",
    "Fs": "a stribeck log with constant velocities dense below vs, and breakaways",
    "vs": "a stribeck log with constant velocities dense around vs",
}


def _sparse(M):
    """CasADi DM (sparse) → scipy CSC."""
    import casadi as ca

    if isinstance(M, ca.DM):
        rows, cols = M.sparsity().get_triplet()
        return sp.csc_matrix((np.asarray(M.nonzeros()), (rows, cols)), shape=M.shape)
    return sp.csc_matrix(M)


def reduced_jacobian(res: FitResult) -> tuple[np.ndarray, int]:
    """Dense single-shooting J (n_res × (n_free + 3·n_logs)) with continuity eliminated by
    forward substitution, and n_free. Only for logs whose open-loop replay is stable (a
    cross-check of the KKT form in the tests; see the module docstring)."""
    j = res.jac
    nf, K, first = j["nf"], j["K"], j["first"]
    Jr, Jg = _sparse(j["Jr"]), _sparse(j["Jg"])
    ind = list(range(nf)) + [nf + 3 * f + i for f in first for i in range(3)]
    dep = sorted(set(range(nf + 3 * K)) - set(ind))
    J_ind = Jr[:, ind].toarray()
    if not dep:
        return J_ind, nf
    A_dep, A_ind = Jg[:, dep].tocsc(), Jg[:, ind].toarray()
    S = -spla.splu(A_dep).solve(A_ind)
    return J_ind + Jr[:, dep] @ S, nf


def solver(A):
    """X = A⁻¹B for a sparse, square, symmetric A, as a function of B (2-D).

    A is equilibrated (rows and columns by √ of their largest entry) before the LU, and the
    solve refined twice: the parameter variances span ten decades (Fc to σ1), and the smallest
    ones are otherwise lost in the round-off of the largest."""
    d = np.sqrt(np.asarray(abs(A).max(axis=1).todense()).ravel())
    d = np.where(d > 0, d, 1.0)
    D = sp.diags(1.0 / d)
    lu = spla.splu((D @ A @ D).tocsc())

    def solve(B):
        X = D @ lu.solve(D @ B)
        for _ in range(2):
            X = X + D @ lu.solve(D @ (B - A @ X))
        return X
    return solve


def _theta_block_of_inverse(A, nf: int) -> np.ndarray:
    """The leading nf×nf block of A⁻¹ (A sparse, square, symmetric), symmetrised."""
    E = np.zeros((A.shape[0], nf))
    E[np.arange(nf), np.arange(nf)] = 1.0
    C = solver(A)(E)[:nf, :]
    return 0.5 * (C + C.T)


def normal_matrix(res: FitResult, a_r: float = 1.0, a_e: float = 1.0):
    """The linearised least squares' matrix over every decision variable: the KKT matrix
    [[H, Gᵀ], [G, 0]] (exact continuity) or H + W·GᵀG (penalised, weight W), with
    H = a_r·JᵀJ + a_e·I on the torque errors ε of the errors-in-variables fit (none otherwise):
    a_r, a_e are the inverse variances of the position residuals and of ε relative to the fit's.
    Both add 1e-12 of the largest diagonal entry, so an unobservable direction gets a huge, not
    a singular, variance (and is flagged)."""
    j = res.jac
    W = j.get("W")
    Jr, Jg = _sparse(j["Jr"]), _sparse(j["Jg"])
    n_e, nw = j.get("n_eps", 0), Jr.shape[1]
    H = a_r * (Jr.T @ Jr)
    if W is not None and math.isfinite(W):
        H = H + W * (Jg.T @ Jg)
    # the ridge from the data's information: a near-zero sensor noise (a_e huge) must not set it
    H = H + 1e-12 * float(H.diagonal().max()) * sp.identity(nw)
    if n_e:
        H = H + sp.diags(np.r_[np.zeros(nw - n_e), np.full(n_e, a_e)])
    H = H.tocsc()
    if (W is None or not math.isfinite(W)) and Jg.shape[0]:
        return sp.bmat([[H, Jg.T], [Jg, None]], format="csc")
    return H


def gauss_newton_rhs(res: FitResult, a_r: float = 1.0, a_e: float = 1.0) -> np.ndarray:
    """Minus the gradient of the linearised least squares at the fit's point, weighted as
    ``normal_matrix(res, a_r, a_e)``: the residuals, the torque errors' prior and, for exact
    continuity, the defects (the KKT rows), else the penalty's. Solved with that matrix, its first
    entries are one Gauss-Newton step over every decision variable."""
    j = res.jac
    Jr = _sparse(j["Jr"])
    nw, n_e = Jr.shape[1], j.get("n_eps", 0)
    g0 = np.asarray(j["g"], float)
    grad = a_r * (Jr.T @ (np.concatenate(res.residuals) / j["sig_r"]))
    grad[nw - n_e:] += a_e * np.asarray(j["eps"], float)
    W = j.get("W")
    if W is None or not math.isfinite(W):
        return -np.r_[grad, g0]
    return -(grad + W * (_sparse(j["Jg"]).T @ g0))


def theta_covariance(res: FitResult) -> tuple[np.ndarray, int, int]:
    """(JᵀJ)⁻¹ on the free log-parameters alone (nodes and initial states eliminated; multiply by
    s²), the residual count and the number of estimated quantities (parameters and initial states).

    Exact continuity: the parameter block of the KKT inverse (module docstring). Penalised
    continuity (weight W): the parameter block of the inverse of [J_r; √W·J_g]ᵀ[J_r; √W·J_g].
    The errors-in-variables fit adds its torque errors' prior, weighted by the variance
    components of ``torque_noise.variance_components`` (``jac["vce"]``) where present.
    """
    j = res.jac
    nf, n_logs = j["nf"], len(j["first"])
    vc = j.get("vce") or {}
    A = normal_matrix(res, vc.get("a_r", 1.0), vc.get("a_e", 1.0))
    return _theta_block_of_inverse(A, nf), _sparse(j["Jr"]).shape[0], nf + 3 * n_logs


def uncertainty(res: FitResult, *, level: float = 0.95) -> dict:
    """Per-parameter estimate, std, interval and identifiability; correlation; weak directions."""
    Cth, n, p = theta_covariance(res)
    nf = Cth.shape[0]
    r = np.concatenate(res.residuals) / res.jac["sig_r"]
    vc = res.jac.get("vce")
    if vc:
        # two variance components, both estimated; Cth is already weighted by them
        dof = max(int(round(n - p - vc["redundancy"])), 1)
        s2 = 1.0 / vc["a_r"]
        Cth = Cth / s2
    else:
        dof = max(n - p, 1)
        s2 = float(r @ r / dof)
    # Eigen-decomposition of the covariance (the inverse information's): a direction of huge
    # variance is a weakly observed one; round-off below zero is a zero variance.
    mu, V = np.linalg.eigh(Cth) if nf else (np.zeros(0), np.zeros((0, 0)))
    mu = np.clip(mu, 0.0, None)
    C = s2 * Cth
    t = float(st.t.ppf(0.5 + level / 2, dof))
    return _summary(res, C, s2, t, mu, V, dof)


def weak_sentence(names: list, log_std: float, t: float) -> str:
    """One plain sentence: which parameters a weak direction mixes and what would pin it."""
    spread = "unbounded" if not math.isfinite(log_std) else f"a factor {math.exp(min(t * log_std, 50)):.3g}"
    which = " and ".join(names) if names else "the parameters"
    pins = "; ".join(f"{n}: {PINNED_BY[n]}" for n in names if n in PINNED_BY)
    return (f"the data barely see {which} (95 % spread {spread} along this direction of JᵀJ); "
            f"what would pin it: {pins}")


def passivity(params: dict) -> bool:
    """The LuGre passivity condition σ2 > σ1·(Fs − Fc)/Fc on the estimates."""
    e = {k: v["estimate"] if isinstance(v, dict) else v for k, v in params.items()}
    return bool(e["sigma2"] > e["sigma1"] * (e["Fs"] - e["Fc"]) / e["Fc"])


def _summary(res, C, s2, t, mu, V_t, dof):
    free = list(res.free)
    nf = len(free)
    params = {}
    for name in res.params:
        est = float(res.params[name])
        if name not in free:
            params[name] = {"estimate": est, "std": 0.0, "ci95_low": est, "ci95_high": est, "identifiable": True,
                            "fixed": True}
            continue
        i = free.index(name)
        std_log = math.sqrt(C[i, i]) if np.isfinite(C[i, i]) and C[i, i] >= 0 else math.inf
        std = est * std_log
        ok = t * std_log <= MAX_REL_HALF_WIDTH
        params[name] = {"estimate": est, "std": std if math.isfinite(std) else None,
                        "ci95_low": est - t * std if ok else 0.0, "ci95_high": est + t * std if ok else None,
                        "identifiable": bool(ok)}
    d = np.sqrt(np.clip(np.diag(C), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        R = C / np.outer(d, d)
    R = np.where(np.isfinite(R), R, 0.0)
    np.fill_diagonal(R, 1.0)
    weak = []
    for k in range(nf):
        log_std = math.sqrt(s2 * mu[k])
        if t * log_std > MAX_REL_HALF_WIDTH:
            comp = {free[i]: float(V_t[i, k]) for i in range(nf) if abs(V_t[i, k]) >= 0.3}
            names = sorted(comp, key=lambda q: -abs(comp[q]))
            weak.append({"direction": comp, "log_std": log_std if math.isfinite(log_std) else None,
                         "sentence": weak_sentence(names, log_std, t)})
    return {"params": params, "correlation": {"names": free, "matrix": R.round(6).tolist()},
            "s_rad": math.sqrt(s2) * res.jac["sig_r"], "dof": dof, "t": t, "weak": weak,
            "cov_eigenvalues": mu.tolist()}
