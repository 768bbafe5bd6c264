"""Uncertainty of the output-error estimate: s²(JᵀJ)⁻¹, Student-t intervals, correlation, and
the weakly observed directions of JᵀJ.

J is the Jacobian of the position residuals with respect to the free parameters (in log form)
and each log's initial state, with the continuity of the multiple shooting eliminated: the
dependent nodes follow from the linearised continuity A_dep·dX_dep + A_ind·dX_ind = 0, so
J = J_ind − J_dep·A_dep⁻¹·A_ind (a sparse solve), the sensitivity of a single-shooting
simulation. The noise variance s² = Σr²/(n − p) comes from the residuals.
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
    """Dense J (n_res × (n_free + 3·n_logs)) with continuity eliminated, and n_free."""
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


def theta_information(res: FitResult) -> tuple[np.ndarray, int, int]:
    """Information JᵀJ on the free log-parameters alone (nodes eliminated), the residual count
    and the number of estimated quantities (parameters and initial states).

    Exact continuity: the reduced (single-shooting) Jacobian, initial states eliminated by a
    Schur complement. Penalised continuity (weight W): the stacked Jacobian [J_r; √W·J_g] over
    every node, and the parameter block of its inverse by a sparse solve.
    """
    j = res.jac
    nf, n_logs = j["nf"], len(j["first"])
    W = j.get("W")
    if W is None or not math.isfinite(W):
        J, nf = reduced_jacobian(res)
        F = J.T @ J
        if J.shape[1] > nf:
            F = F[:nf, :nf] - F[:nf, nf:] @ np.linalg.pinv(F[nf:, nf:]) @ F[nf:, :nf]
        return F, J.shape[0], J.shape[1]
    Jr, Jg = _sparse(j["Jr"]), _sparse(j["Jg"])
    Ja = sp.vstack([Jr, math.sqrt(W) * Jg]).tocsc()
    Fa = (Ja.T @ Ja).tocsc()
    ridge = 1e-12 * float(Fa.diagonal().max())
    Fa = Fa + ridge * sp.identity(Fa.shape[0], format="csc")
    E = np.zeros((Fa.shape[0], nf))
    E[np.arange(nf), np.arange(nf)] = 1.0
    Cth = spla.splu(Fa).solve(E)[:nf, :]
    Cth = 0.5 * (Cth + Cth.T)
    return np.linalg.pinv(Cth, hermitian=True), Jr.shape[0], nf + 3 * n_logs


def uncertainty(res: FitResult, *, level: float = 0.95) -> dict:
    """Per-parameter estimate, std, interval and identifiability; correlation; weak directions."""
    Fth, n, p = theta_information(res)
    nf = Fth.shape[0]
    r = np.concatenate(res.residuals) / res.jac["sig_r"]
    dof = max(n - p, 1)
    s2 = float(r @ r / dof)
    # Eigen-decomposition of the information: a zero eigenvalue is an infinite variance, never a
    # division by round-off.
    lam_t, V_t = np.linalg.eigh(Fth) if nf else (np.zeros(0), np.zeros((0, 0)))
    tiny = lam_t <= (lam_t.max() if nf else 1.0) * 1e-14
    inv = np.where(tiny, np.inf, 1.0 / np.where(tiny, 1.0, lam_t))
    C = _cov_with_inf(V_t, inv) * s2 if nf else np.zeros((0, 0))
    t = float(st.t.ppf(0.5 + level / 2, dof))
    return _summary(res, C, s2, t, lam_t, V_t, dof)
def _cov_with_inf(V, inv):
    """V·diag(inv)·Vᵀ where inv may hold inf: entries touched by an infinite direction are inf."""
    fin = np.isfinite(inv)
    C = (V[:, fin] * inv[fin]) @ V[:, fin].T
    if fin.all():
        return C
    touched = np.abs(V[:, ~fin]).max(axis=1) > 1e-8
    C[np.ix_(touched, touched)] = np.inf
    return C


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


def _summary(res, C, s2, t, lam_t, V_t, dof):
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
        lk = lam_t[k]
        log_std = math.inf if lk <= 0 else math.sqrt(s2 / lk)
        if t * log_std > MAX_REL_HALF_WIDTH:
            comp = {free[i]: float(V_t[i, k]) for i in range(nf) if abs(V_t[i, k]) >= 0.3}
            names = sorted(comp, key=lambda q: -abs(comp[q]))
            weak.append({"direction": comp, "log_std": log_std if math.isfinite(log_std) else None,
                         "sentence": weak_sentence(names, log_std, t)})
    return {"params": params, "correlation": {"names": free, "matrix": R.round(6).tolist()},
            "s_rad": math.sqrt(s2) * res.jac["sig_r"], "dof": dof, "t": t, "weak": weak,
            "eigenvalues": lam_t.tolist()}
