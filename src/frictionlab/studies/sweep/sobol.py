"""Sobol indices from a stored Saltelli sweep: SALib's analysis on the complete matrix.

A ``design.kind = "saltelli"`` sweep plans SALib's Saltelli matrix (``planning.unit_samples``):
N base points, N·(D + 2) samples without second order, sample id = row of the matrix. Here the
metric of one case is put back in sample-id order and handed to ``SALib.analyze.sobol.analyze``,
which returns the first-order (S1) and total (ST) indices with bootstrap confidence intervals.

SALib needs every row: a failed or missing run stops the analysis with a ``SobolError`` that
lists the sample ids, never a result computed from a NaN-filled matrix.
"""

import numpy as np

from ...errors import IntegrationError


class SobolError(IntegrationError):
    """The Saltelli matrix of a case is incomplete (failed or missing runs): no indices."""


def problem(axes: list[dict]) -> dict:
    """SALib's problem dict for the spec's axes (the analysis uses only their number and names;
    the sweep already mapped the unit matrix onto each axis' range)."""
    return {"num_vars": len(axes), "names": [a["path"] for a in axes], "bounds": [[0.0, 1.0]] * len(axes)}


def analyse_matrix(names: list[str], Y: np.ndarray, *, num_resamples: int = 1000, conf_level: float = 0.95,
                   seed: int = 0) -> list[dict]:
    """S1, S1_conf, ST, ST_conf per input from the outputs Y of a Saltelli matrix (second order
    off), in SALib's row order. One dict per input: {input, S1, S1_conf, ST, ST_conf}."""
    from SALib.analyze import sobol

    d = len(names)
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 1 or Y.size % (d + 2) or Y.size == 0:
        raise SobolError(f"a Saltelli matrix for {d} inputs has N·{d + 2} rows; got {Y.size}")
    if not np.all(np.isfinite(Y)):
        raise SobolError(f"non-finite outputs at rows {np.flatnonzero(~np.isfinite(Y)).tolist()}")
    prob = {"num_vars": d, "names": list(names), "bounds": [[0.0, 1.0]] * d}
    res = sobol.analyze(prob, Y, calc_second_order=False, num_resamples=num_resamples, conf_level=conf_level,
                        seed=seed)
    return [{"input": n, "S1": float(res["S1"][j]), "S1_conf": float(res["S1_conf"][j]),
             "ST": float(res["ST"][j]), "ST_conf": float(res["ST_conf"][j])} for j, n in enumerate(names)]


def analyse(table, spec: dict, case: str, *, metric: str = "rms_rad", log: bool = False, **kw) -> list[dict]:
    """Sobol indices of ``metric`` (of its natural log with ``log``) of ``case`` from a stored
    saltelli sweep (``spec``: the manifest's spec dict). Raises SobolError listing the failed and
    the missing sample ids."""
    if spec.get("design") != "saltelli":
        raise SobolError(f"Sobol indices need design.kind = \"saltelli\" (this sweep's design is {spec.get('design')!r})")
    d = len(spec["axes"])
    n_rows = spec["draws"] * (d + 2)
    sub = table[table["case"] == case]
    failed = sorted(int(i) for i in sub.loc[sub["status"] != "ok", "sample_id"])
    missing = sorted(set(range(n_rows)) - set(int(i) for i in sub["sample_id"]))
    if failed or missing:
        parts = []
        if failed:
            errors = sub.loc[sub["status"] != "ok", "error"].astype(str)
            parts.append(f"{len(failed)} failed run(s), sample ids {failed} (first error: {errors.iloc[0]})")
        if missing:
            parts.append(f"{len(missing)} missing run(s), sample ids {_ranges(missing)} (rerun the sweep to fill them)")
        raise SobolError(case=case, message=f"case {case!r}: SALib needs the complete Saltelli matrix of {n_rows} runs; "
                         + "; ".join(parts) + ". No indices computed.")
    Y = sub.sort_values("sample_id")[metric].to_numpy(dtype=float)
    if log:
        if np.any(Y <= 0):
            raise SobolError(case=case, message=f"case {case!r}: log of {metric} needs positive values")
        Y = np.log(Y)
    return analyse_matrix([a["path"] for a in spec["axes"]], Y, **kw)


def _ranges(ids: list[int]) -> str:
    """Compact sample-id list: [0-3, 7, 9-12]."""
    out, start = [], None
    for i, x in enumerate(ids):
        if start is None:
            start = x
        if i + 1 == len(ids) or ids[i + 1] != x + 1:
            out.append(f"{start}" if start == x else f"{start}-{x}")
            start = None
    return "[" + ", ".join(out) + "]"
