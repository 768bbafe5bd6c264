"""The sweep store on damaged and foreign files (real files, real damage): every batch is checked
on resume and on read; a bad batch is moved to quarantine/ with a warning and its runs run again;
reading leaves it out with a warning; the CLI names the path of an OSError that carries none."""

import argparse
import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sweep_support import write_spec

from frictionlab.cli import main, os_error_text
from frictionlab.errors import DataWarning
from frictionlab.studies.sweep import load, plan, read, summarise, sweep


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A small real sweep (4 runs in 2 batches of 2) and its table, copied by each test."""
    folder = tmp_path_factory.mktemp("clean")
    spec = write_spec(folder, draws=4, cases=("pd_true",), t_end=0.5)
    table = sweep(spec, folder / "out", batch=2)
    assert len(list((folder / "out" / "runs").glob("part-*.parquet"))) == 2
    return folder, table.set_index("run_id")


def _copy(clean, tmp_path) -> tuple[Path, Path]:
    shutil.copytree(clean[0], tmp_path / "w")
    return tmp_path / "w" / "spec.toml", tmp_path / "w" / "out"


def _first_batch(out: Path) -> Path:
    return sorted((out / "runs").glob("part-*.parquet"))[0]


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _empty(path):
    path.write_bytes(b"")


def _overwrite(path, at):
    data = bytearray(path.read_bytes())
    data[at:at + 16] = b"\xff" * 16
    path.write_bytes(bytes(data))


def _overwrite_middle(path):
    _overwrite(path, path.stat().st_size // 2)


def _overwrite_first_page(path):
    """Bytes of the first column's data page (the footer stays sound: the page checksum fails)."""
    _overwrite(path, pq.ParquetFile(path).metadata.row_group(0).column(0).data_page_offset + 24)


def _flip_run_id_bit_in_file(path):
    """One bit of a stored run_id flipped in place (the hex ids are stored as literals)."""
    data = bytearray(path.read_bytes())
    run_id = pq.read_table(path).column("run_id")[0].as_py().encode()
    at = data.index(run_id)
    data[at + 3] ^= 0x01
    path.write_bytes(bytes(data))


def _flip_run_id_bit_valid_file(path):
    """The same flip written as a valid Parquet file (footer and checksums sound): only the run id
    check can catch it."""
    table = pq.read_table(path)
    ids = table.column("run_id").to_pylist()
    ids[0] = ids[0][:3] + chr(ord(ids[0][3]) ^ 0x01) + ids[0][4:]
    pq.write_table(table.set_column(0, "run_id", pa.array(ids)), path)


DAMAGE = [_truncate, _empty, _overwrite_middle, _overwrite_first_page, _flip_run_id_bit_in_file, _flip_run_id_bit_valid_file]


@pytest.mark.parametrize("damage", DAMAGE, ids=lambda f: f.__name__.strip("_"))
def test_damaged_batch_is_read_around_quarantined_and_rerun(clean, tmp_path, damage, capsys):
    spec, out = _copy(clean, tmp_path)
    bad = _first_batch(out)
    lost = set(pq.read_table(bad).column("run_id").to_pylist())
    damage(bad)
    with pytest.warns(DataWarning, match=rf"batch {bad.name} is damaged or foreign .*left out"):
        partial = read(out)
    assert len(partial) == 2 and not set(partial["run_id"]) & lost
    with pytest.warns(DataWarning):
        assert summarise(out).is_file()
    # resume through the CLI: one warning line naming the quarantined file, the lost runs run again
    assert main(["sweep", str(spec), "--out", str(out), "--json"]) == 0
    captured = capsys.readouterr()
    assert "None" not in captured.err and "Traceback" not in captured.err
    assert f"frictionlab sweep: warning: batch {bad.name} is damaged or foreign" in captured.err
    assert "quarantine" in captured.err
    counts = json.loads(captured.out.strip().splitlines()[-1])
    assert counts["done"] == 2 and counts["skipped"] == 2
    assert [p.name for p in (out / "quarantine").iterdir()] == [bad.name]
    table = read(out).set_index("run_id")
    ref = clean[1]
    assert sorted(table.index) == sorted(ref.index) == sorted(r["run_id"] for r in plan(load(spec)))
    assert table["rms_rad"].equals(ref.loc[table.index, "rms_rad"])  # re-run bit for bit
    manifest = json.loads((out / "manifest.json").read_text())
    assert sorted(manifest["batches"]) == sorted(p.name for p in (out / "runs").glob("part-*.parquet"))
    assert sum(manifest["batches"].values()) == 4


def test_foreign_and_duplicate_batches_and_old_manifests(clean, tmp_path):
    """A batch copied in under another name is not in the manifest: quarantined, nothing re-run.
    A format-1 manifest (no batch entries) is read, its sound batches adopted, the copy (runs
    stored twice) quarantined; a row count other than the manifest entry's is quarantined."""
    spec, out = _copy(clean, tmp_path)
    first = _first_batch(out)
    shutil.copy(first, out / "runs" / "part-99999999999999999999-copy.parquet")
    with pytest.warns(DataWarning, match="run.s. already stored in an earlier batch"):
        assert len(read(out)) == 4
    with pytest.warns(DataWarning, match="not listed in manifest.json"):
        t = sweep(spec, out)
    assert t.attrs["sweep"]["done"] == 0 and len(t) == 4

    manifest = json.loads((out / "manifest.json").read_text())
    del manifest["batches"]
    manifest["format"] = 1
    (out / "manifest.json").write_text(json.dumps(manifest))
    shutil.copy(first, out / "runs" / "part-99999999999999999999-copy2.parquet")
    with pytest.warns(DataWarning, match="already stored in an earlier batch"):
        t = sweep(spec, out)
    assert t.attrs["sweep"]["done"] == 0 and len(t) == 4
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["format"] == 2 and sorted(manifest["batches"]) == sorted(p.name for p in (out / "runs").iterdir())

    manifest["batches"][first.name] += 1
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.warns(DataWarning, match="2 rows, its manifest entry says 3"):
        t = sweep(spec, out)
    assert t.attrs["sweep"]["done"] == 2 and len(t) == 4 and t["run_id"].is_unique


def test_damaged_plan_and_manifest(clean, tmp_path, capsys):
    spec, out = _copy(clean, tmp_path)
    _truncate(out / "plan.parquet")
    with pytest.warns(DataWarning, match="plan.parquet.* is damaged or not this spec's plan: written again"):
        assert sweep(spec, out).attrs["sweep"]["done"] == 0
    assert len(pq.read_table(out / "plan.parquet")) == 4 * len(load(spec).available)
    _overwrite_middle(out / "manifest.json")
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "manifest.json' is damaged" in err and "Traceback" not in err


def test_cli_names_the_path_of_an_oserror_without_filename():
    args = argparse.Namespace(out=Path("/some/dir"), spec="robustness", json=False)
    text = os_error_text(OSError("Couldn't deserialize thrift: TProtocolException"), args)
    assert text == "Couldn't deserialize thrift: TProtocolException (working on out '/some/dir')"
    assert os_error_text(PermissionError(13, "Permission denied", "/x/y"), args) == "Permission denied: '/x/y'"
    assert "None" not in os_error_text(OSError(), args)



def test_store_errors_without_a_filename_get_the_path():
    from frictionlab.studies.sweep.store import _naming

    with pytest.raises(OSError) as info, _naming(Path("/x/runs/part-1.parquet")):
        raise OSError("IOError: Couldn't write")  # pyarrow's kind: no errno, no filename
    assert info.value.filename == "/x/runs/part-1.parquet" and info.value.strerror == "IOError: Couldn't write"
    with pytest.raises(OSError) as info, _naming(Path("/x/y")):
        raise FileNotFoundError(2, "No such file or directory", "/other")
    assert info.value.filename == "/other"
