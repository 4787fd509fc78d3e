#!/usr/bin/env python3
"""Generated C size and compile time of the stage functions (pacgen.backends.structured.stage_code) against
the nlp backend's whole-OCP CasADi file, across N (the table of docs/stages.md).

    nice -n 10 python benchmarks/stage_code.py [SPEC ...] [--horizon 15 30 60] [--out DIR]

For each spec and N: the stage functions' ``<p>_stages.c`` and the nlp backend's ``<p>_casadi.c``
(what ``pacgen build --backend nlp --no-validate`` generates), each compiled alone with the
Makefile's flags for generated code (gcc -std=c99 -O2 -fPIC, the backends' warning list); bytes
of C, seconds of gcc (wall, and CPU: user + sys, less sensitive to the load), the text (code and constants) and the data + bss (static RAM) of the
object (``size``), and for the stage functions the largest CasADi work arrays (the caller's buffer). The terminal ingredients are
designed once per spec (they do not depend on N). Not part of the test suite: timings depend on
the machine and its load.
"""

from __future__ import annotations

import argparse
import datetime
import json
import resource
import subprocess
import time
from pathlib import Path

from pacgen import design, load_problem
from pacgen.backends import common, nlp
from pacgen.backends.structured import stage_code
from pacgen.stages import Stages

FLAGS = ["-std=c99", "-O2", "-fPIC", "-fvisibility=hidden", "-Wall", "-Wextra", *common.GEN_SILENCE]


def compile_one(src: Path) -> dict:
    obj = src.with_suffix(".o")
    t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(["gcc", *FLAGS, "-c", str(src), "-o", str(obj)], capture_output=True, text=True)
    seconds, r1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    if proc.returncode:
        raise SystemExit(proc.stderr)
    text, data, bss = (int(v) for v in subprocess.run(["size", str(obj)], capture_output=True, text=True,
                                                       check=True).stdout.split("\n")[1].split()[:3])
    return {"c_bytes": src.stat().st_size, "compile_s": round(seconds, 2), "compile_cpu_s": round(cpu, 2), "text_bytes": text,
            "data_bss_bytes": data + bss}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="*", default=["paper_input", str(Path(__file__).parent / "specs" / "point_mass_6.toml")])
    ap.add_argument("--horizon", type=int, nargs="+", default=[15, 30, 60])
    ap.add_argument("--out", default="/tmp/stage_code_bench")
    ap.add_argument("--only", choices=["stages", "nlp"], help="measure one of the two only")
    args = ap.parse_args()
    rows = []
    for spec in args.specs:
        base = load_problem(spec)
        terminal = design.terminal(base)
        for N in args.horizon:
            p = base.replace(horizon=N)
            d = Path(args.out) / f"{p.name}_{N}"
            row = {"spec": p.name, "N": N}
            if args.only != "nlp":
                t0 = time.perf_counter()
                stages = Stages(p, terminal)
                stage_code.generate(stages, d / "stages", "pg")
                gen = time.perf_counter() - t0
                row["stages"] = {**compile_one(d / "stages" / "pg_stages.c"), "generate_s": round(gen, 2),
                                 "work": stage_code.work_sizes(stage_code.renamed(stages.functions, "pg"))}
            if args.only != "stages":
                t0 = time.perf_counter()
                nlp.generate(p, d / "nlp", "pg", terminal, options={"solver": "sqpmethod"})
                gen = time.perf_counter() - t0
                row["nlp"] = {**compile_one(d / "nlp" / "pg_casadi.c"), "generate_s": round(gen, 2)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(json.dumps({"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes"),
                      "rows": rows}))


if __name__ == "__main__":
    main()
