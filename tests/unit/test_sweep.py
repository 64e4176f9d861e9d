"""hil-gateway sweep: spec parsing, seeds and draws, plant draws, the local pool and Ray engines, streaming
to runs.jsonl with kill + --resume, failed runs, a settings grid's chart and table, --rerun.

Runs are short (the no2 controller, 1-3 s of Test 1) to keep the file well under two minutes.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil_gateway.hil.sweep.campaign import (
    RUNS_FILE,
    RunStore,
    SweepError,
    comparable,
    rerun,
    run_sweep,
)
from hil_gateway.hil.sweep.engines import LocalEngine, RayEngine
from hil_gateway.hil.sweep.plant import PlantDrawError, apply_plant_draws, read_robot_doc
from hil_gateway.hil.sweep.spec import (
    SweepSpecError,
    expand_tasks,
    load_sweep_file,
    override_spec,
    parse_set_arg,
    spec_from_dict,
)
from hil_gateway.hil.sweep.task import STATUS_FAILED, STATUS_OK

ROOT = Path(__file__).resolve().parents[2]


def small_doc(samples: int = 2, duration_s: float = 1.5, **sweep) -> dict:
    """A short sweep of Test 1 with the no2 controller and two plant draws (ideal profile: the controller
    sees the plant's state from the first cycle, so a run has exactly duration_s / 0.02 cycles)."""
    return {
        "sweep": {
            "scenarios": ["test1"],
            "samples": samples,
            "seed": 7,
            "controller": "no2",
            "plant_profile": "ideal",
            "duration_s": duration_s,
            "worst_by": "max_abs_error_x_m",
            **sweep,
        },
        "plant": {
            "body.mass_kg": {"nominal": 278.0, "tolerance": 40.0, "distribution": "uniform"},
            "wheel.coulomb_nm": {"nominal": 2.0, "tolerance": 1.0, "distribution": "normal"},
        },
    }


def toml_text(doc: dict) -> str:
    """A minimal TOML writer for the test documents (tables of scalars, lists and inline tables)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
        return repr(v)

    out = []
    for table, body in doc.items():
        out.append(f"[{table}]")
        out += [f"{json.dumps(k)} = {val(v)}" for k, v in body.items()]
    return "\n".join(out) + "\n"


# ---- spec parsing ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "doc, needles",
    [
        ({"sweep": {"scenarios": ["test1"]}, "plants": {}}, ["unknown table(s) ['plants']"]),
        ({"sweep": {"scenarios": ["test1"], "samples": 0}}, ["[sweep] samples", ">= 1"]),
        ({"sweep": {"scenarios": ["test1"], "sample": 3}}, ["unknown key(s) in [sweep]", "sample"]),
        ({"sweep": {"scenarios": ["nosuch"]}}, ["[sweep] scenarios", "nosuch"]),
        ({"sweep": {"scenarios": ["test1"], "mode": "hil"}}, ["[sweep] mode", "'hil'"]),
        (
            {
                "sweep": {"scenarios": ["test1"]},
                "plant": {"body.mass_kg": {"nominal": 1.0, "tolerance": 1.0, "distribution": "gauss"}},
            },
            ["[plant] body.mass_kg", "distribution must be one of", "'gauss'"],
        ),
        (
            {
                "sweep": {"scenarios": ["test1"]},
                "plant": {"body.mass_kg": {"nominal": 1.0, "distribution": "normal"}},
            },
            ["[plant] body.mass_kg", "missing ['tolerance']"],
        ),
        (
            {"sweep": {"scenarios": ["test1"]}, "plant": {"body.mas_kg": 3.0}},
            ["[plant] body.mas_kg", "'mas_kg'"],
        ),
        (
            {"sweep": {"scenarios": ["test1"]}, "plant": {"surface": {"choices": ["dry_asphalt", "lava"]}}},
            ["[plant] surface", "unknown surface 'lava'"],
        ),
        (
            {
                "sweep": {"scenarios": ["test1"]},
                "sensors": {
                    "ins.position_noise_m": {"nominal": 0.01, "tolerance": 0.0, "distribution": "uniform"}
                },
            },
            ["[sensors] ins.position_noise_m", "plant profile"],
        ),
        (
            {"sweep": {"scenarios": ["test1"]}, "settings": {"r_uu": [1.0]}},
            ["[settings] r_uu", "not a controller"],
        ),
        (
            {"sweep": {"scenarios": ["test1"]}, "settings": {"np_steps": [2.5]}},
            ["[settings] np_steps", "int"],
        ),
        (
            {"sweep": {"scenarios": ["test1"], "controller": "no2"}, "settings": {"np_steps": [20, 3]}},
            ["[settings] np_steps=3", "invalid for controller no2", "Nc"],
        ),
        (
            {"sweep": {"scenarios": ["test1"], "mode": "demo"}, "plant": {"body.mass_kg": 300.0}},
            ["[plant] body.mass_kg", "mode 'demo'"],
        ),
    ],
)
def test_spec_errors_name_the_file_the_table_and_the_key(tmp_path, doc, needles):
    p = tmp_path / "bad.toml"
    p.write_text(toml_text(doc))
    with pytest.raises(SweepSpecError) as e:
        load_sweep_file(p)
    msg = str(e.value)
    assert str(p) in msg
    for n in needles:
        assert n in msg, msg


def test_spec_errors_for_bad_toml_and_bad_flags(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[sweep\nscenarios = 1\n")
    with pytest.raises(SweepSpecError, match="broken.toml: not valid TOML"):
        load_sweep_file(p)
    with pytest.raises(SweepSpecError, match=r"--set r_u=abc: r_u takes float values"):
        parse_set_arg("r_u=abc")
    with pytest.raises(SweepSpecError, match="--set r_u: expected KEY=V1,V2"):
        parse_set_arg("r_u")
    assert parse_set_arg("r_u=0.5,2") == ("r_u", [0.5, 2.0])
    assert parse_set_arg("traction_factor=none,0.5") == ("traction_factor", [None, 0.5])


def test_shipped_example_parses_and_round_trips():
    spec = load_sweep_file("example")
    assert spec.scenarios == ("test1",) and spec.samples == 8 and spec.mode == "sim"
    assert {d.key for d in spec.draws} >= {"body.mass_kg", "tire.surfaces.dry_asphalt.c1"}
    again = spec_from_dict(json.loads(json.dumps(spec.to_dict())), src=spec.source)
    assert again == spec
    # unquoted dotted keys in TOML arrive as nested tables and are the same draws
    nested = spec_from_dict(
        {
            "sweep": {"scenarios": ["test1"]},
            "plant": {"body": {"mass_kg": {"nominal": 278.0, "tolerance": 28.0, "distribution": "normal"}}},
        }
    )
    assert [d.key for d in nested.draws] == ["body.mass_kg"]
    flagged = override_spec(spec, scenarios=["test2"], samples=3, sets=["r_u=0.5,1"])
    assert flagged.scenarios == ("test2",) and flagged.samples == 3
    assert dict(flagged.settings) == {"r_u": (0.5, 1.0)}


# ---- seeds and draws -------------------------------------------------------------------------------


def test_seeds_and_draws_are_deterministic_and_shared_across_cells():
    doc = small_doc(samples=4)
    doc["settings"] = {"r_u": [0.5, 2.0]}
    spec = spec_from_dict(doc)
    a, b = expand_tasks(spec), expand_tasks(spec_from_dict(doc))
    assert a == b and len(a) == 8
    assert len({t.run_id for t in a}) == 8
    cell0, cell1 = a[:4], a[4:]
    assert [t.seed for t in cell0] == [t.seed for t in cell1]  # the same plants in every cell
    assert [t.draws for t in cell0] == [t.draws for t in cell1]
    assert len({t.seed for t in cell0}) == 4
    # adding a key leaves the other keys' draws as they were
    doc2 = small_doc(samples=4)
    doc2["plant"]["wheel.viscous_nms"] = {"nominal": 0.1, "tolerance": 0.05, "distribution": "uniform"}
    c = expand_tasks(spec_from_dict(doc2))
    assert [t.draws["body.mass_kg"] for t in c] == [t.draws["body.mass_kg"] for t in cell0]
    # another sweep seed: other draws
    d = expand_tasks(spec_from_dict(small_doc(samples=4, seed=8)))
    assert [t.draws["body.mass_kg"] for t in d] != [t.draws["body.mass_kg"] for t in cell0]


def test_distributions_stay_in_their_band():
    doc = small_doc(samples=400)
    doc["plant"]["surface"] = {"choices": ["dry_asphalt", "wet_asphalt"]}
    tasks = expand_tasks(spec_from_dict(doc))
    m = np.array([t.draws["body.mass_kg"] for t in tasks])
    c = np.array([t.draws["wheel.coulomb_nm"] for t in tasks])
    assert m.min() >= 238.0 and m.max() <= 318.0 and abs(m.mean() - 278.0) < 5.0
    assert m.std() == pytest.approx(80.0 / math.sqrt(12.0), rel=0.15)  # uniform over +-40
    assert c.min() >= 1.0 and c.max() <= 3.0
    assert c.std() == pytest.approx(1.0 / 3.0, rel=0.2)  # sigma = tolerance / 3
    surfaces = [t.draws["surface"] for t in tasks]
    assert 120 < surfaces.count("wet_asphalt") < 280


def test_apply_plant_draws_maps_robot_toml_keys_and_refuses_the_rest():
    doc = read_robot_doc()
    s = apply_plant_draws({"body.mass_kg": 300.0, "leg.steer_max_deg": 30.0, "surface": "wet_asphalt"}, doc)
    assert s.params.mass_kg == 300.0
    assert s.params.leg.steer_max_rad == pytest.approx(math.radians(30.0))
    assert s.surface == "wet_asphalt"
    assert doc["body"]["mass_kg"] == 278.0  # the controller's document is untouched
    assert apply_plant_draws({}, doc).params is None
    with pytest.raises(PlantDrawError, match=r"\[body\] mass_kg: must be > 0"):
        apply_plant_draws({"body.mass_kg": -1.0}, doc)
    with pytest.raises(PlantDrawError, match="neither 'surface', a robot.toml leaf"):
        apply_plant_draws({"ins.position_noise_m": 0.01}, doc)  # not a profile key (position_rms_m is)


def test_sensor_and_profile_draws_become_plant_profile_overrides():
    doc = read_robot_doc()
    s = apply_plant_draws({"ins.position_rms_m": 0.02, "params.mass_scale": 1.1}, doc, profile="bitnaza")
    assert s.params is None and s.profile.name == "bitnaza"
    assert s.profile.ins.position_rms_m == 0.02 and s.profile.params.mass_scale == 1.1
    assert apply_plant_draws({}, doc, profile="ideal").profile.ins.position_rms_m == 0.0
    with pytest.raises(PlantDrawError, match="ins"):
        apply_plant_draws({"ins.position_rms_m": -1.0}, doc, profile="bitnaza")


# ---- engines ---------------------------------------------------------------------------------------


def _double_or_die(x: int) -> int:
    """Task function of the engine test: odd inputs kill the worker process."""
    if x % 2:
        os._exit(3)
    return 2 * x


def test_local_engine_survives_a_dying_worker():
    got = list(LocalEngine(workers=2, preload=[]).run(_double_or_die, range(6)))
    assert sorted(t for t, _, _ in got) == list(range(6))
    for t, out, err in got:
        if t % 2:
            assert out is None and "exit code 3" in err
        else:
            assert out == 2 * t and err is None


# ---- sweeps ----------------------------------------------------------------------------------------


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    # the plant mass is drawn from {278, -1}: find a sweep seed that gives both among 4 samples
    for seed in range(50):
        doc = small_doc(samples=4, duration_s=1.0, seed=seed)
        doc["plant"] = {"body.mass_kg": {"choices": [278.0, -1.0]}}
        tasks = expand_tasks(spec_from_dict(doc))
        masses = [t.draws["body.mass_kg"] for t in tasks]
        if 0 < masses.count(-1.0) < 4:
            break
    spec = spec_from_dict(doc)
    res = run_sweep(spec, tmp_path, LocalEngine(workers=2), plots=False)
    recs = RunStore(tmp_path).load()
    assert len(recs) == 4 and res.ran == 4
    for t in tasks:
        r = recs[t.run_id]
        if t.draws["body.mass_kg"] < 0:
            assert r["status"] == STATUS_FAILED and r["metrics"] is None
            assert "[body] mass_kg: must be > 0" in r["error"]
        else:
            assert r["status"] == STATUS_OK and r["error"] is None
            assert r["metrics"]["cycles"] == 50
            assert (tmp_path / "runs" / t.run_id / "run_log.npz").exists()
    summary = json.loads((tmp_path / "summary.json").read_text())
    (cell,) = summary["cells"]
    assert cell["failed"] == masses.count(-1.0) and cell["recorded"] == 4
    assert summary["runs_failed"] == masses.count(-1.0)
    assert any("[body] mass_kg" in e for e in cell["errors"])
    # the folder is taken now: a second sweep without --resume is refused
    with pytest.raises(SweepError, match="--resume"):
        run_sweep(spec, tmp_path, LocalEngine(workers=1), plots=False)


def test_settings_grid_gives_the_chart_and_the_better_setting_on_the_worst_case(tmp_path):
    doc = small_doc(samples=2, duration_s=3.0)
    doc["settings"] = {"r_u": [0.5, 8.0]}
    spec = spec_from_dict(doc)
    run_sweep(spec, tmp_path, LocalEngine(workers=2), plots=True)
    recs = RunStore(tmp_path).load()
    assert len(recs) == 4 and all(r["status"] == STATUS_OK for r in recs.values())
    worst = {}
    for r in recs.values():
        lab = r["settings_label"]
        worst[lab] = max(worst.get(lab, 0.0), r["metrics"]["max_abs_error_x_m"])
    assert set(worst) == {"r_u=0.5", "r_u=8"}
    assert worst["r_u=0.5"] != worst["r_u=8"]  # the torque weight changes the tracking
    better = min(worst, key=worst.get)
    summary = json.loads((tmp_path / "summary.json").read_text())
    comp = summary["settings_comparison"]["test1"]
    assert comp["best_on_worst_case"] == better
    assert {r["settings_label"]: r["worst"] for r in comp["rows"]} == pytest.approx(worst)
    table = (tmp_path / "report" / "settings.md").read_text()
    assert f"| {better} (better) |" in table
    chart = tmp_path / summary["files"]["settings_vs_error"]
    assert chart.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for cell in summary["cells"]:
        assert cell["metrics"]["max_abs_error_x_m"]["max"] == pytest.approx(worst[cell["settings_label"]])
        assert set(cell["metrics"]["solve_ms_p99"]) >= {"p50", "p95", "max"}
        assert (tmp_path / summary["files"]["worst_runs"][f"test1/{cell['settings_label']}"]).exists()
    assert (tmp_path / summary["files"]["error_distributions"]["test1"]).exists()
    # --rerun of the worst seed of the worse setting reproduces it, with its plots
    worse = max(worst, key=worst.get)
    cell = next(c for c in summary["cells"] if c["settings_label"] == worse)
    (rr,) = rerun(tmp_path, cell["worst"]["seed"], settings_label=worse)
    assert rr.differences == [] and rr.recorded is not None
    assert (rr.folder / "tracking.png").exists()
    assert rr.record["metrics"]["max_abs_error_x_m"] == worst[worse]


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines() if path.exists() else []


def _bytes(path: Path) -> bytes:
    return path.read_bytes() if path.exists() else b""


def test_killed_sweep_resumes_without_rerunning_finished_runs(tmp_path):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(toml_text(small_doc(samples=6, duration_s=3.0)))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "hil_gateway.cli", "sweep", "--config", str(cfg), "--out", str(out)]
    runs = out / RUNS_FILE
    proc = subprocess.Popen(
        [*cmd, "--workers", "1", "--no-plots"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the kill takes its workers too
    )
    try:
        deadline = time.monotonic() + 120.0
        while b"\n" not in _bytes(runs) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)  # a crash: no chance to clean up
    finally:
        proc.wait(timeout=30)
    before = runs.read_text().split("\n")[:-1]  # whole lines only: the kill may cut the last one
    assert 1 <= len(before) < 6, "the sweep should have been killed midway"
    done_ids = [json.loads(ln)["run_id"] for ln in before]

    res = subprocess.run(
        [*cmd, "--resume", "--workers", "2", "--no-plots"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    after = _lines(runs)
    assert len(after) == 6
    assert after[: len(before)] == before  # finished runs untouched
    ids = [json.loads(ln)["run_id"] for ln in after]
    assert len(set(ids)) == 6  # none ran twice
    assert f"{6 - len(before)} runs now, {len(before)} already done" in res.stdout
    assert f"({len(before)} resumed)" in res.stderr  # the progress line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_recorded"] == 6 and summary["runs_failed"] == 0
    assert set(done_ids) < set(ids)


@pytest.fixture
def local_ray(monkeypatch):
    """A Ray started by the test on this machine only: loopback, 2 CPUs, no dashboard, no usage stats."""
    ray = pytest.importorskip("ray")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    monkeypatch.setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # bind to 127.0.0.1, not the host's IP
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    from ray._private import ray_constants  # read once at import: make it follow the variable

    monkeypatch.setattr(ray_constants, "ENABLE_RAY_CLUSTER", False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        assert {n["NodeManagerAddress"] for n in ray.nodes()} == {"127.0.0.1"}
        yield ray
    finally:
        ray.shutdown()


def test_ray_engine_gives_the_same_runs_as_the_local_pool(tmp_path, local_ray):
    doc = small_doc(samples=2, duration_s=1.5)
    doc["settings"] = {"r_u": [1.0, 4.0]}
    spec = spec_from_dict(doc)
    run_sweep(spec, tmp_path / "ray", RayEngine(), plots=False)
    assert local_ray.is_initialized()  # the engine used the test's Ray and left it running
    run_sweep(spec, tmp_path / "local", LocalEngine(workers=2), plots=False)
    on_ray = RunStore(tmp_path / "ray").load()
    local = RunStore(tmp_path / "local").load()
    assert len(on_ray) == len(local) == 4
    assert {r["pid"] for r in on_ray.values()}.isdisjoint({os.getpid()})
    for rid, rec in local.items():
        assert rec["status"] == STATUS_OK
        assert comparable(on_ray[rid]) == comparable(rec)
    s_ray = json.loads((tmp_path / "ray" / "summary.json").read_text())
    s_loc = json.loads((tmp_path / "local" / "summary.json").read_text())
    assert (
        s_ray["settings_comparison"]["test1"]["best_on_worst_case"]
        == (s_loc["settings_comparison"]["test1"]["best_on_worst_case"])
    )
