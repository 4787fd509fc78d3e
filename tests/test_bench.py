"""`pacgen bench`: the JSON schema, interleaved timing, pinning, static memory and code size.

Not a timed unit test: only the structure and the obvious order of magnitude (C faster than IPOPT)
are asserted; the figures themselves are in docs/benchmarks.md.
"""

from __future__ import annotations

import json
import os

import pytest

from pacgen import cli
from pacgen.analysis import bench
from pacgen.problem import spec

ROW_KEYS = {"backend", "horizon", "median_us", "p90_us", "p99_us", "max_us", "samples",
            "iterations_median", "ratio_to_reference"}

SIZE_OUTPUT = """   text\t   data\t    bss\t    dec\t    hex\tfilename
  81234\t    512\t      0\t  81746\t  13f52\tpaper_input_nlp.o (ex libpaper_input_nlp.a)
 111829\t    120\t      8\t 111957\t  1b555\tpaper_input_nlp_casadi.o (ex libpaper_input_nlp.a)
 193063\t    632\t      8\t 193703\t  2f4a7\t(TOTALS)
"""


def test_parse_size_takes_the_totals_line():
    assert bench.parse_size(SIZE_OUTPUT) == {"text": 193063, "data": 632, "bss": 8, "total": 193703}
    assert bench.parse_size("garbage") is None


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
        assert r["samples"] == 12 and r["horizon"] == 10
        assert 0 < r["median_us"] <= r["p90_us"] <= r["p99_us"] <= r["max_us"]
    assert rows["reference"]["ratio_to_reference"] == 1.0
    assert 0 < rows["nlp"]["ratio_to_reference"] < 1.0        # C (timed inside C) beats IPOPT
    assert rows["reference"]["workspace_bytes"] is None and rows["reference"]["code_size"] is None
    assert rows["nlp"]["workspace_bytes"] > 0
    cs = rows["nlp"]["code_size"]
    assert cs["total"] == cs["text"] + cs["data"] + cs["bss"] > 0


def test_horizon_sweep_table_and_plot(tmp_path, capsys):
    png = tmp_path / "sweep.png"
    code = cli.main(["bench", "--backend", "reference", "--steps", "3", "--repeat", "1", "--horizon", "4", "8",
                     "--cores", "all", "--plot", str(png), "--quiet"])
    assert code == 0
    text = capsys.readouterr().out
    assert png.stat().st_size > 0
    assert "reference     4" in text and "reference     8" in text


def test_bad_core_is_a_clear_error(capsys):
    assert cli.main(["bench", "--backend", "reference", "--cores", "9999", "--quiet"]) == 2
    assert "--cores" in capsys.readouterr().err


def test_bench_all_includes_rti():
    report = bench.run(spec.load("paper_input"), "all", steps=3, repeat=1)
    assert [r["backend"] for r in report["results"]] == ["reference", "nlp", "rti"]
    rti = report["results"][2]
    assert rti["workspace_bytes"] > 0 and rti["code_size"]["total"] > 0
