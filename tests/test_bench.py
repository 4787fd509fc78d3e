"""`pacgen bench`: the JSON schema, interleaved timing, pinning, static memory and code size.

Not a timed unit test: only the structure and the obvious order of magnitude (C faster than IPOPT)
are asserted; the figures themselves are in docs/benchmarks.md.
"""

from __future__ import annotations

import json
import os
import re
import stat

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pacgen import cli
from pacgen.analysis import bench, deadline
from pacgen.backends import targets
from pacgen.problem import spec

ROW_KEYS = {"backend", "variant", "label", "horizon", "loop", "startup_us", "startup_max_us", "startup_samples", "median_us", "p90_us",
            "p99_us", "max_us", "samples", "iterations_median", "ratio_to_reference"}

SIZE_OUTPUT = """   text\t   data\t    bss\t    dec\t    hex\tfilename
  81234\t    512\t      0\t  81746\t  13f52\tpaper_input_nlp.o (ex libpaper_input_nlp.a)
 111829\t    120\t      8\t 111957\t  1b555\tpaper_input_nlp_casadi.o (ex libpaper_input_nlp.a)
 193063\t    632\t      8\t 193703\t  2f4a7\t(TOTALS)
"""


def test_parse_size_takes_the_totals_line():
    assert targets.parse_size(SIZE_OUTPUT) == {"text": 193063, "data": 632, "bss": 8, "total": 193703}
    assert targets.parse_size("garbage") is None


MEMORY_KEYS = {"ram_bytes", "text_bytes", "compile_s", "stack_bytes", "stack", "largest_frame_bytes"}


def assert_memory(row):
    """The memory fields of a compiled controller: present, positive, RAM = data + bss + workspace."""
    assert set(row) >= MEMORY_KEYS | {"workspace_bytes", "code_size"}
    cs = row["code_size"]
    assert row["ram_bytes"] == cs["data"] + cs["bss"] + row["workspace_bytes"] >= row["workspace_bytes"] > 0
    assert row["text_bytes"] == cs["text"] > 0 and row["compile_s"] > 0
    assert row["stack_bytes"] is None and "not measured" in row["stack"]
    assert row["largest_frame_bytes"] > 0 and row["largest_frame_bytes"] < row["ram_bytes"]


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(1, 2**31), st.integers(0, 2**28), st.integers(0, 2**28), st.integers(1, 2**28),
       st.floats(0.01, 1e3), st.integers(1, 2**16))
def test_memory_fields_are_consistent(ws, data, bss, text, seconds, frame):
    m = bench.memory(ws, {"text": text, "data": data, "bss": bss, "total": text + data + bss}, seconds,
                     (frame, "f"))
    assert m["ram_bytes"] == data + bss + ws >= ws and m["text_bytes"] == text and m["compile_s"] == seconds
    assert m["stack_bytes"] is None and m["largest_frame_bytes"] == frame
    none = bench.memory(None, None, None, None)              # the reference: nothing compiled
    assert set(none) == set(m) and all(v is None for v in none.values())


def _closed_form_slope(N, y):
    x, z = np.log(np.asarray(N, float)), np.log(np.asarray(y, float))
    return float(np.sum((x - x.mean()) * (z - z.mean())) / np.sum((x - x.mean()) ** 2))


@settings(max_examples=80, deadline=None, derandomize=True)
@given(st.lists(st.integers(1, 500), min_size=2, max_size=6, unique=True), st.floats(-2.0, 4.0),
       st.floats(1e-3, 1e6), st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6))
def test_growth_exponent_against_the_closed_form(N, p, c, wiggle):
    exact = [c * n ** p for n in N]
    assert bench.growth_exponent(N, exact) == pytest.approx(p, abs=1e-7)
    noisy = [v * np.exp(w) for v, w in zip(exact, wiggle)]   # off the power law: the OLS slope of log-log
    assert bench.growth_exponent(N, noisy) == pytest.approx(_closed_form_slope(N, noisy), rel=1e-9, abs=1e-9)


def test_growth_exponent_undefined_cases():
    assert bench.growth_exponent([30], [1.0]) is None
    assert bench.growth_exponent([30, 30], [1.0, 2.0]) is None
    assert bench.growth_exponent([15, 30], [1.0, 0.0]) is None
    assert bench.growth_exponent([15, 30], [1.0, None]) is None


def test_growth_per_backend_and_in_the_table():
    rows = []
    for n in (15, 30, 60):
        rows.append({"backend": "reference", "horizon": n, "median_us": 5.0 * n ** 1.5, "ram_bytes": None,
                     "text_bytes": None})
        rows.append({"backend": "nlp", "horizon": n, "median_us": 2.0 * n ** 2, "ram_bytes": 100 * n,
                     "text_bytes": 7 * n ** 0.5})
    g = bench.growth(rows)
    assert g["nlp"]["time"] == pytest.approx(2.0) and g["nlp"]["ram"] == pytest.approx(1.0)
    assert g["nlp"]["text"] == pytest.approx(0.5)
    assert g["reference"]["time"] == pytest.approx(1.5) and g["reference"]["ram"] is None
    report = {"machine": {"cpu_model": "cpu", "cores": 2, "pinned_cores": [1], "date_utc": "today"},
              "settings": {"spec": "s", "steps": 3, "repeat": 1, "warmup": 0},
              "results": [], "growth": g}
    text = bench.table(report)
    assert re.search(r"nlp +time N\^2\.00, ram N\^1\.00, text N\^0\.50", text)
    assert re.search(r"reference +time N\^1\.50, ram -", text)


def test_machine_info_names_the_cpu_and_cores():
    m = bench.machine_info([0])
    assert m["cpu_model"] and m["cores"] == os.cpu_count() and m["pinned_cores"] == [0]


def test_select_backends():
    assert bench.select_backends(["reference", "nlp", "reference"]) == ["reference", "nlp"]
    assert bench.select_backends("all")[:2] == ["reference", "nlp"]
    with pytest.raises(spec.SpecError):
        bench.select_backends(["fast"])


def test_bench_reference_and_nlp_json(capsys):
    before = os.sched_getaffinity(0)
    code = cli.main(["bench", "--backend", "reference", "nlp", "--steps", "6", "--repeat", "2",
                     "--json", "--quiet"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert os.sched_getaffinity(0) == before                 # the library restores the affinity
    m = out["machine"]
    assert m["cpu_model"] and m["cores"] >= 1 and len(m["pinned_cores"]) == 1
    rows = {r["backend"]: r for r in out["results"]}
    assert set(rows) == {"reference", "nlp"}
    for r in rows.values():
        assert set(r) >= ROW_KEYS
        assert r["samples"] == 10 and r["startup_samples"] == 2 and r["horizon"] == 10 and r["loop"] == "python"
        assert 0 < r["median_us"] <= r["p90_us"] <= r["p99_us"] <= r["max_us"]
        assert 0 < r["startup_us"] <= r["startup_max_us"]
    assert rows["reference"]["ratio_to_reference"] == pytest.approx(1.0, rel=1e-15)
    assert 0 < rows["nlp"]["ratio_to_reference"] < 1.0        # C (timed inside C) beats IPOPT
    assert rows["reference"]["workspace_bytes"] is None and rows["reference"]["code_size"] is None
    assert all(rows["reference"][k] is None for k in MEMORY_KEYS)
    cs = rows["nlp"]["code_size"]
    assert cs["total"] == cs["text"] + cs["data"] + cs["bss"] > 0
    assert_memory(rows["nlp"])
    assert "growth" not in out                                  # one horizon: no exponent


def test_horizon_sweep_table_and_plot(tmp_path, capsys):
    png = tmp_path / "sweep.png"
    code = cli.main(["bench", "--backend", "reference", "--steps", "3", "--repeat", "1", "--horizon", "4", "8",
                     "--cores", "all", "--plot", str(png), "--quiet"])
    assert code == 0
    text = capsys.readouterr().out
    assert png.stat().st_size > 0
    assert re.search(r"^reference +4 ", text, re.M) and re.search(r"^reference +8 ", text, re.M)
    assert "growth in N" in text and re.search(r"^ +reference +time N\^", text, re.M)


def test_bad_core_is_a_clear_error(capsys):
    assert cli.main(["bench", "--backend", "reference", "--cores", "9999", "--quiet"]) == 2
    assert "--cores" in capsys.readouterr().err


def test_bench_all_includes_rti():
    report = bench.run(spec.load("paper_input"), "all", steps=3, repeat=1)
    assert [r["backend"] for r in report["results"]] == ["reference", "nlp", "rti"]
    rti = report["results"][2]
    assert rti["workspace_bytes"] > 0 and rti["code_size"]["total"] > 0
    assert_memory(rti)
    assert_memory(report["results"][1])


def test_timing_stats_split_the_start_up_from_the_steady_state():
    runs = [np.array([3e-3, 1e-5, 2e-5, 4e-5]), np.array([5e-3, 3e-5, 1e-5, 9e-5])]
    t = bench.timing_stats(runs)
    rest = 1e6 * np.array([1e-5, 2e-5, 4e-5, 3e-5, 1e-5, 9e-5])
    assert t["startup_us"] == pytest.approx(4000.0) and t["startup_max_us"] == pytest.approx(5000.0)
    assert t["median_us"] == pytest.approx(np.median(rest)) and t["max_us"] == pytest.approx(90.0)
    assert t["p99_us"] == pytest.approx(np.percentile(rest, 99)) and t["p99_us"] < 100  # start-up left out
    assert t["samples"] == 6 and t["startup_samples"] == 2
    empty = bench.timing_stats([])
    assert empty["median_us"] is None and empty["startup_us"] is None and empty["samples"] == 0


def test_ratio_to_reference_is_one_for_the_reference_with_an_even_count():
    """An even count whose median is the mean of two values that do not add exactly in binary."""
    ref = [np.array([0.1, 0.7, 0.2]), np.array([0.3, 0.1, 0.6]), np.array([9.0, 0.1 + 0.2, 0.7])]
    rows = [{"backend": "reference", "horizon": 10, **bench.timing_stats(ref)},
            {"backend": "nlp", "horizon": 10, **bench.timing_stats([np.array([1.0, 0.01, 0.03])])},
            {"backend": "rti", "horizon": 20, **bench.timing_stats([np.array([1.0, 0.01, 0.03])])}]
    bench.add_ratios(rows)
    assert rows[0]["ratio_to_reference"] == pytest.approx(1.0, rel=1e-15)
    assert rows[1]["ratio_to_reference"] == pytest.approx(0.02 / np.median([0.7, 0.2, 0.1, 0.6, 0.3, 0.7]))
    assert rows[2]["ratio_to_reference"] is None           # no reference at N = 20


def fake_main(tmp_path, lines, code=0):
    exe = tmp_path / "main"
    exe.write_text("#!/bin/sh\n" + "".join(f"echo '{line}'\n" for line in lines) + f"exit {code}\n")
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    return exe


def test_run_main_parses_the_example_loop_output(tmp_path):
    exe = fake_main(tmp_path, ["0 0.000000 1.000000 -0.5 0.2 0.04 1  # ok, 1234.5 us",
                               "1 0.100000 1.000000 -0.5 0.2 0.04 -5  # fallback, 12.3 us"])
    times, statuses = bench.run_main(exe, [], 2)
    assert times == pytest.approx([1234.5e-6, 12.3e-6]) and statuses.tolist() == [1, -5]
    with pytest.raises(bench.SolverError, match="1 of 2 steps"):
        bench.run_main(fake_main(tmp_path, ["0 0.0 1  # ok, 1.0 us"], code=1), [], 2)


def test_realtime_prefix_falls_back_and_says_why(monkeypatch):
    monkeypatch.setattr(bench.shutil, "which", lambda name: None)
    prefix, rt = bench.realtime_prefix()
    assert prefix == [] and rt["policy"] == "SCHED_OTHER" and "chrt" in rt["reason"]


def test_bench_c_loop_times_the_generated_main(capsys):
    code = cli.main(["bench", "--backend", "reference", "rti", "--steps", "4", "--repeat", "2", "--loop", "c",
                     "--json", "--quiet"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"]["loop"] == "c"
    rows = {r["backend"]: r for r in out["results"]}
    assert rows["reference"]["loop"] == "python" and rows["rti"]["loop"] == "c"
    rti = rows["rti"]
    assert rti["samples"] == 6 and rti["startup_samples"] == 2 and rti["realtime"]["policy"] in ("SCHED_FIFO",
                                                                                               "SCHED_OTHER")
    assert 0 < rti["median_us"] <= rti["max_us"] and rti["startup_us"] > 0
    assert sum(rti["statuses"].values()) == 8
    assert 0 < rti["ratio_to_reference"] < 1.0


@pytest.mark.parametrize("args, option", [(["--steps", "1"], "--steps"), (["--repeat", "0"], "--repeat"),
                                          (["--warmup", "-1"], "--warmup")])
def test_bench_bad_numbers_name_the_option(capsys, args, option):
    assert cli.main(["bench", "--backend", "reference", "--quiet", *args]) == 2
    assert option in capsys.readouterr().err


def spec_with_dt(tmp_path, dt: float) -> str:
    """paper_input with a sampling time (a file SPEC for the command line)."""
    path = tmp_path / f"dt_{dt:g}.toml"
    path.write_text(spec.builtin_text("paper_input").replace("\nhorizon = ", f"\ndt = {dt!r}\nhorizon = ", 1))
    return str(path)


def test_deadline_count_counts_the_solves_slower_than_dt():
    d = deadline.count([[1e-3, 3e-3], [2e-3, np.nan]], 2e-3)
    assert d == {"dt_s": 2e-3, "misses": 1, "solves": 3, "worst_s": 3e-3}     # 2e-3 is on time
    assert deadline.count([1.0], None) is None and deadline.line(None) is None
    both = deadline.merged([d, deadline.count([5e-3, 1e-4], 2e-3), None], 2e-3)
    assert both["misses"] == 2 and both["solves"] == 5 and both["worst_s"] == 5e-3
    assert "2 of 5 solves" in deadline.line(both) and "dt = 2 ms" in deadline.line(both)


def test_deadline_line_ties_its_counts_to_the_table():
    """The deadline counts the start-ups, the table's samples and max do not: the sentence says
    how its count splits, and names a slowest solve that is a start-up as one."""
    row = {"samples": 295, "startup_samples": 5, "max_us": 1095.0,
           "deadline": deadline.count([1.68e-3] + [1e-3] * 299, 0.05)}
    text = bench.deadline_line(row)
    assert "0 of 300 timed solves (295 steady-state + 5 start-up)" in text
    assert "slowest 1.68 ms (a start-up; steady-state max 1,095 us)" in text, text
    row["max_us"] = 1680.0
    assert "start-up;" not in bench.deadline_line(row)


def test_bench_counts_deadline_misses_only_with_dt(tmp_path, capsys):
    """Every solve takes more than a nanosecond and less than a day: with dt = 1 ns all steps
    miss, with dt = 1 day none; without dt the report says nothing of deadlines."""
    args = ["--backend", "reference", "--steps", "3", "--repeat", "1", "--quiet"]
    for dt, missed in ((1e-9, True), (86400.0, False)):
        assert cli.main(["bench", spec_with_dt(tmp_path, dt), *args, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        d = out["results"][0]["deadline"]
        assert out["settings"]["dt_s"] == dt and d["solves"] == 3 and d["misses"] == (3 if missed else 0)
    assert cli.main(["bench", spec_with_dt(tmp_path, 1e-9), *args]) == 0
    assert "deadline misses (solve slower than dt = 1e-06 ms, on this host): 3 of 3" in capsys.readouterr().out
    assert cli.main(["bench", *args, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert "deadline" not in out["results"][0] and out["settings"]["dt_s"] is None
    assert cli.main(["bench", *args]) == 0
    assert "deadline" not in capsys.readouterr().out
