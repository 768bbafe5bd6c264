"""The whole calibration path on synthetic data (docs/calibrate.md): experiments on a "real"
axis (Olsson et al. 1998, Table 2) → identify → tune → codegen, and the tracking of the loop
tuned on the identified model against the paper's loop on its nominal model, both run on the
true axis."""

import json
import re

import numpy as np
import pytest

from frictionlab import scenario as scen
from frictionlab.cli import main
from frictionlab.integrate import Horizon
from frictionlab.loop.closed import simulate

AXIS = {"m": 0.0023, "sigma0": 260.0, "sigma1": 0.6, "sigma2": 0.0176, "Fc": 0.28, "Fs": 0.33, "vs": 0.01}


def axis_toml() -> str:
    text = scen.preset_text("paper")
    for k, v in AXIS.items():
        text = re.sub(rf"(?m)^{k}\s*=\s*[0-9.eE+-]+", f"{k} = {v!r}", text)
    return text + "\n[sampling]\nTs = 0.001\nencoder_counts = 65536\n"


@pytest.mark.slow
def test_calibration_pipeline(tmp_path, capsys):
    axis = tmp_path / "axis.toml"
    axis.write_text(axis_toml())
    logs = []
    for kind in ("stribeck", "presliding", "excitation"):
        logs.append(tmp_path / f"{kind}.csv")
        assert main(["experiment", str(axis), "--kind", kind, "--out", str(logs[-1]), "--seed", "1"]) == 0
    held = tmp_path / "heldout.csv"
    assert main(["experiment", str(axis), "--kind", "excitation", "--out", str(held), "--seed", "2"]) == 0
    capsys.readouterr()
    model = tmp_path / "model.toml"
    assert main(["identify", *map(str, logs), "--validate", str(held), "--out", str(model), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"status", "continuity", "params", "correlation", "residual_rms_rad", "validation_rms_rad",
                        "passivity", "iterations", "wall_s"}
    # One data set: every parameter within 20 % of the truth (on this axis the exact stage may not
    # converge; the penalised fit's measured bias was ~10 % on sigma0 and ~17 % on vs, and where
    # continuity is not exact no interval is claimed: docs/calibrate.md); the four the accuracy
    # targets hold to 2 % are within 2 %.
    exact = out["continuity"] == "exact"
    for k, e in out["params"].items():
        assert abs(e["estimate"] / AXIS[k] - 1) < 0.20, (k, e)
        if not exact:
            assert not e["identifiable"] and e["ci95_high"] is None, (k, e)
    for k in ("m", "Fc", "Fs", "sigma2"):
        assert out["params"][k]["identifiable"] == exact, k
        assert abs(out["params"][k]["estimate"] / AXIS[k] - 1) < 0.02, (k, out["params"][k])
    # Held-out excitation, free-run simulation: the identified model against the paper's nominal
    # model (the model a user would otherwise start from) on the same log.
    from frictionlab.ident.fit import simulate_log
    from frictionlab.ident.logs import read_log
    from frictionlab.ident.params import PARAM_NAMES, plant_vector

    lg = read_log(held)
    nominal_p = dict(zip(PARAM_NAMES, plant_vector(scen.load("paper").plant)))
    rms_nominal_model = float(np.sqrt(np.mean((simulate_log(lg, nominal_p) - lg.y) ** 2)))
    report = [f"held-out RMS: identified {out['validation_rms_rad']:.3g} rad, paper nominal {rms_nominal_model:.3g} rad"
              f" (continuity {out['continuity']}, {out['iterations']} iterations, {out['wall_s']:.0f} s)"]
    assert out["validation_rms_rad"] < 0.5 * rms_nominal_model
    ident = scen.load(model)
    assert ident.plant.m == pytest.approx(out["params"]["m"]["estimate"])
    assert main(["simulate", str(model), "--case", "npd_nl_rej", "--json"]) == 0
    assert main(["codegen", str(model), "--out", str(tmp_path / "c")]) == 0
    assert (tmp_path / "c" / "Makefile").exists()
    # Gains for the identified axis, then C from the tuned scenario.
    tuned_path = tmp_path / "tuned.toml"
    assert main(["tune", str(model), "--case", "npd_nl_rej", "--method", "gradient", "--starts", "1", "--max-iter", "8",
                 "--out", str(tuned_path), "--json"]) == 0
    tune_out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    report.append(f"tune: {tune_out}")
    assert main(["codegen", str(tuned_path), "--out", str(tmp_path / "c_tuned")]) == 0
    assert (tmp_path / "c_tuned" / "Makefile").exists()
    tuned = scen.load(tuned_path)

    # The paper's NPD loop with the inertia of the identified model vs the paper's nominal one,
    # both on the true axis.
    true_plant = scen.load(axis).plant
    nominal = scen.load("paper")
    horizon = Horizon(t_end=10.0, dt_out=1e-3)
    rms_ident = simulate(true_plant, ident.reference, ident.case("npd_nl_rej"), horizon=horizon,
                         tol=ident.tolerances).metrics["rms_rad"]
    rms_nom = simulate(true_plant, nominal.reference, nominal.case("npd_nl_rej"), horizon=horizon,
                       tol=nominal.tolerances).metrics["rms_rad"]
    report.append(f"npd_nl_rej on the true axis: identified-model loop RMS {rms_ident:.4g} rad, "
                  f"nominal-model loop RMS {rms_nom:.4g} rad")
    # Without `tune`, only the inertia of feedforward and observer changes (the gains are the
    # paper's): measured, the identified inertia does not improve this loop (docs/calibrate.md);
    # it must not break it either.
    assert np.isfinite(rms_ident) and rms_ident <= 2.0 * rms_nom
    # The loop tuned on the identified model, on the true axis: what the pipeline is for.
    rms_tuned = simulate(true_plant, tuned.reference, tuned.case("npd_nl_rej"), horizon=horizon,
                         tol=tuned.tolerances).metrics["rms_rad"]
    report.append(f"npd_nl_rej tuned on the identified model, on the true axis: RMS {rms_tuned:.4g} rad")
    assert rms_tuned < 0.5 * rms_nom

    # Where the friction model itself is used: model-based LuGre compensation (Canudas de Wit et
    # al. 1995) with the identified parameters against the paper's nominal ones, on the true axis.
    from frictionlab.ocp.ladder import model_based_case

    def mb(model):
        case = model_based_case("lugre_ff", model.friction, m=model.m)
        return simulate(true_plant, nominal.reference, case, horizon=horizon, tol=nominal.tolerances).metrics["rms_rad"]

    rms_mb_ident, rms_mb_nom = mb(ident.plant), mb(nominal.plant)
    report.append(f"LuGre compensation on the true axis: identified model RMS {rms_mb_ident:.4g} rad, "
                  f"paper nominal model RMS {rms_mb_nom:.4g} rad")
    with capsys.disabled():                    # the figures docs/calibrate.md quotes
        print("\n" + "\n".join(report))
    assert rms_mb_ident < 0.5 * rms_mb_nom
