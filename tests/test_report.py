"""`pacgen report`: the page's content, its bad input, and the page in a real browser (headless
Chromium): every figure decodes, no script or console error, and the screenshot is not blank."""

from __future__ import annotations

import base64
import dataclasses
import io
import re
import shutil
import subprocess
import sys

import matplotlib.image
import numpy as np
import pytest

from pacgen import backends, cli
from pacgen.analysis import html, report
from pacgen.problem import spec

TINY = report.Settings(runs=12, bench_steps=3, bench_repeat=1, horizons=(10,), validate_steps=3, region_grid=5,
                       trajectories=1)
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars"]
SECTIONS = ("problem", "design", "closed-loop", "validation", "bench", "montecarlo", "machine")


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    messages = []
    problem = spec.load("paper_input").replace(dt=1e-9, state_names=("position", "velocity"), state_units=("m", "m/s"))
    path = report.write(problem, "paper_input", out, settings=TINY, log=messages.append)
    return path, path.read_text(), messages


def chromium(args, tmp_path):
    exe = shutil.which("chromium")
    if exe is None:
        pytest.skip("chromium is not installed (.ci/run installs it)")
    proc = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args],
                          capture_output=True, text=True, timeout=180)
    return proc


def test_the_page_has_every_section_its_commands_and_inlined_figures(page):
    path, text, messages = page
    assert path.name == "report.html"
    for anchor in SECTIONS:
        assert f'<section id="{anchor}">' in text
    for command in ("pacgen design paper_input", "pacgen simulate paper_input", "pacgen validate paper_input",
                    "pacgen bench paper_input --backend reference --json",
                    "pacgen bench paper_input", "pacgen montecarlo paper_input --backend"):
        assert command in text
    images = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(images) == 3 == text.count("<img ")          # closed loop, terminal set, Monte Carlo
    assert "No horizon-scaling plot: one horizon (N = 10) was timed" in text   # one point is no curve
    for data in images:
        pixels = matplotlib.image.imread(io.BytesIO(base64.b64decode(data)), format="png")
        assert pixels.shape[0] > 100 and pixels.shape[1] > 100
    assert 'src="http' not in text and "<link" not in text  # self-contained
    assert "On the Stability Properties of Perception-aware" in text
    # the eps and the verdict of the Monte Carlo run are on the page
    assert re.search(r"Verdict: <span class=\"(pass|fail)\">(VIOLATED|NOT SHOWN VIOLATED)</span>", text)
    # a proof sentence only where the verdict is not VIOLATED
    assert ("The data prove P[violation] &lt;= eps" in text) == ("NOT SHOWN VIOLATED</span>" in text)
    assert "Fallbacks: " in text
    # the Monte Carlo runs the registry's real-time backend, whatever the timings said
    assert f"pacgen montecarlo paper_input --backend {backends.REAL_TIME}" in text
    assert backends.REGISTRY[backends.REAL_TIME].real_time
    assert [m for m in messages if m.startswith("report [")][-1].startswith("report [6/6]")


def test_the_page_opens_with_the_verdict_of_every_section(page):
    text = page[1]
    summary = text.index('<section id="summary">')
    assert summary < text.index("<nav>") < text.index('<section id="problem">')
    block = text[summary:text.index("</section>", summary)]
    for anchor in SECTIONS:
        assert f'href="#{anchor}"' in block
    assert re.search(r"Summary: <span class=\"(pass|fail)\">(all \d+ checks pass|\d+ of \d+ checks FAIL)</span>", block)
    for label in ("nlp", "rti"):                 # the variant of every controller is named
        assert re.search(rf"{label} \((stage|sqpmethod|riccati|osqp)\) against IPOPT", block)


def test_report_with_a_failed_check_exits_1_and_says_so_at_the_top(tmp_path):
    """A budget of one iteration fails the validation (and the Monte Carlo fallback check): the
    page and the command's output open with the failed checks, and the exit code is 1."""
    proc = subprocess.run([sys.executable, "-m", "pacgen", "report", "paper_input", "--quick", "--runs", "12",
                           "--budget", "1", "--quiet", "--out", str(tmp_path)], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    assert re.search(r"summary: \d+ of \d+ checks pass; FAILED: .*Validation", proc.stdout)
    assert "Traceback" not in proc.stderr
    text = (tmp_path / "report.html").read_text()
    block = text[text.index('<section id="summary">'):text.index("<nav>")]
    assert re.search(r'Summary: <span class="fail">\d+ of \d+ checks FAIL</span>', block)
    assert block.count('<span class="fail">FAIL</span>') >= 2          # both C controllers' validation
    assert "--budget 1" in text                                          # the rerun commands carry the option


def test_the_page_names_the_coordinates_and_counts_deadline_misses(page):
    """dt = 1 ns: every timed solve misses its deadline, in the timing table and the Monte Carlo text."""
    text = page[1]
    assert "<td>x[1]</td><td>velocity</td><td>m/s</td>" in text and "<td>u[1]</td><td>u[1]</td><td>-</td>" in text
    assert "<th>deadline misses</th>" in text and "sampling time dt = 1e-09 s" in text
    rows = re.findall(r"<td[^>]*>(\d+) of (\d+)</td>", text)
    assert rows and all(a == b for a, b in rows)
    assert re.search(r"deadline misses \(solve slower than dt = 1e-06 ms, on this host\): (\d+) of \1 solves", text)


def test_without_dt_the_page_says_nothing_of_deadlines():
    p = spec.load("paper_input")
    assert "<td>dt</td><td>not given</td>" in report.problem_section(p, "paper_input").replace(' class="num"', "")
    row = {"backend": "reference", "horizon": 10, "startup_us": 1.0, "median_us": 1.0, "p90_us": 1.0, "p99_us": 1.0,
           "max_us": 1.0, "samples": 3, "ratio_to_reference": 1.0, "workspace_bytes": None, "code_size": None}
    bench_report = {"machine": {"cpu_model": "cpu", "pinned_cores": [1], "date_utc": "today"},
                    "settings": {"dt_s": None}, "results": [row]}
    assert "deadline" not in report.bench_section(bench_report, "paper_input", TINY).lower()


def test_the_problem_section_names_each_bound_and_says_when_there_is_no_process_noise():
    """The boxes (2) per variable, by name and unit; B^e = 0 reads "process noise: none", not
    the npsi and Sigma^psi that then do not enter (19a)."""
    p = spec.load("quadrotor")
    text = html_text(report.problem_section(p, "quadrotor"))
    assert "-10 &lt;= p_x &lt;= 10 [m]" in text and f"{p.input_names[0]} &lt;= {p.u_max[0]:g}" in text
    assert not np.any(p.Be) and "process noise: none (B^e = 0)" in text and "<td>npsi</td><td>none (B^e = 0)" in text
    driven = dataclasses.replace(p, Be=np.eye(p.ne, p.npsi))
    text = html_text(report.problem_section(driven, "quadrotor"))
    assert "process noise: none" not in text and f"<td>npsi</td><td>{p.npsi}</td>" in text


def html_text(page: str) -> str:
    return page.replace(' class="num"', "")


def test_table_and_text_are_escaped():
    t = html.table(["a<b", "verdict"], [["<script>x</script>", html.verdict(False)]])
    assert "<script>" not in t and "&lt;script&gt;" in t and "a&lt;b" in t
    assert '<td><span class="fail">FAIL</span></td>' in t        # the module's own markup is kept


def test_headless_chromium_loads_every_figure_without_errors(page, tmp_path):
    path = page[0]
    proc = chromium(["--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000", "--dump-dom",
                     path.as_uri()], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    status = re.search(r'<span id="page-status"([^>]*)>([^<]*)</span>', proc.stdout)
    assert status, proc.stdout[-2000:]
    attrs = dict(re.findall(r'data-(\w+)="(\d+)"', status.group(1)))
    assert attrs == {"images": "3", "loaded": "3", "errors": "0"}, status.group(0)
    assert "3 of 3 figures loaded" in status.group(2)
    console = [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]
    assert console == []


def test_headless_chromium_screenshot_is_not_blank(page, tmp_path):
    shot = tmp_path / "shot.png"
    proc = chromium([f"--screenshot={shot}", "--window-size=1100,1600", page[0].as_uri()], tmp_path)
    assert proc.returncode == 0 and shot.exists(), proc.stderr[-2000:]
    pixels = matplotlib.image.imread(shot)[..., :3]
    assert pixels.shape[:2] == (1600, 1100)
    white = np.all(pixels > 0.98, axis=-1).mean()
    assert 0.3 < white < 0.995                                # mostly page background, but text and tables
    assert pixels.std() > 0.05 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50


def test_a_broken_figure_is_reported_by_the_page_status(tmp_path):
    """The check itself can fail: one undecodable image is counted as not loaded."""
    bad = tmp_path / "bad.html"
    good = html.figure(_png_bytes(), "ok", "ok")
    bad.write_text(html.page("t", "", [("a", "A", good + '<img src="data:image/png;base64,AAAA" alt="x">')], ""))
    proc = chromium(["--virtual-time-budget=5000", "--dump-dom", bad.as_uri()], tmp_path)
    status = re.search(r'<span id="page-status"([^>]*)>', proc.stdout)
    assert dict(re.findall(r'data-(\w+)="(\d+)"', status.group(1))) == {"images": "2", "loaded": "1", "errors": "0"}


def _png_bytes() -> bytes:
    buf = io.BytesIO()
    matplotlib.image.imsave(buf, np.linspace(0, 1, 400).reshape(20, 20), format="png")
    return buf.getvalue()


@pytest.mark.parametrize("args, option", [(["--runs", "0"], "--runs"), (["--out", "/proc/pacgen-report"], "--out"),
                                          (["--jobs", "0"], "--jobs")])
def test_bad_input_exits_2_naming_the_option(capsys, args, option):
    assert cli.main(["report", "paper_input", "--quick", "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert option in err and "Traceback" not in err


def test_report_jobs_reach_the_monte_carlo_check_with_montecarlos_default(monkeypatch, capsys):
    """`pacgen report --jobs J` runs its Monte Carlo check on J processes; without it on every
    core, as `pacgen montecarlo` (both helps say so)."""
    from pacgen.analysis import montecarlo as mc

    seen = []

    def stop(*a, **kw):
        seen.append(kw["jobs"])
        raise KeyboardInterrupt

    monkeypatch.setattr(mc, "run", stop)
    p = spec.load("paper_input")
    for jobs in (1, None):
        with pytest.raises(KeyboardInterrupt):
            report.montecarlo_section(p, "paper_input", "nlp", None, report.Settings.make(p, True, None, jobs), print)
        assert seen[-1] == jobs
    for command in ("report", "montecarlo"):
        with pytest.raises(SystemExit):
            cli.main([command, "--help"])
        assert re.search(r"--jobs JOBS\s+worker processes[^(]*\(default:\s+all\s+cores", capsys.readouterr().out), command


def test_out_below_a_file_is_named(tmp_path, capsys):
    """Not writable for root either: a folder cannot be made below a regular file."""
    (tmp_path / "file").write_text("x")
    assert cli.main(["report", "--quick", "--quiet", "--out", str(tmp_path / "file" / "sub")]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "Traceback" not in err


# ----------------------------------------------------------------------------- the page's text

REPR = [(r"`", "a literal backtick"), (r"\[\d+(, \d+)*\]", "a Python list of integers"),
        (r"[\[{(]'|'[\]})]|\{\"", "a quoted Python repr"), (r"\b(None|True|False)\b", "a Python constant"),
        (r"\barray\(|\bnp\.", "a numpy repr"), (r"\{-?\d+: ", "a Python dict")]
MAX_WORDS = 60


def prose(page_html: str) -> list:
    """The page's sentences outside tables and code: paragraphs and figure captions."""
    import html as html_lib

    body = re.sub(r"<(style|script|table|pre|code)\b.*?</\1>", " ", page_html, flags=re.S)
    parts = re.findall(r"<(?:p|figcaption)\b[^>]*>(.*?)</(?:p|figcaption)>", body, flags=re.S)
    text = [html_lib.unescape(re.sub(r"<[^>]+>", "", p)).strip() for p in parts]
    return [s for t in text for s in re.split(r"(?<=[.!?])\s+(?=[A-Z])", t) if s]


def text_rule_breaks(sentences: list) -> list:
    """(rule, sentence) for every sentence with a backtick, a Python repr or too long a run."""
    out = [(why, s) for s in sentences for pattern, why in REPR if re.search(pattern, s)]
    out += [(f"{len(s.split())} words (more than {MAX_WORDS})", s) for s in sentences if len(s.split()) > MAX_WORDS]
    out += [("more than one semicolon", s) for s in sentences if s.count(";") > 1]
    return out


def test_the_text_rules_catch_what_they_are_for():
    bad = ["Pinned to core(s) [1].", "Statuses {'-5': 5, '0': 25}.", "Run `pacgen design`.",
           " ".join(["word"] * 70) + ".", "One; two; three."]
    assert len(text_rule_breaks(bad)) == len(bad)
    good = ["The 95% interval is [0.1116, 0.1955].", "K_f = [-0.52 -2.2; 0 0] (LQR).", "Fig. 2 shows it."]
    assert text_rule_breaks(good) == []
    assert prose("<p>A b. C d.</p><table><tr><td>[1]</td></tr></table>") == ["A b.", "C d."]


def test_the_page_text_has_no_backticks_reprs_or_run_on_sentences(page):
    sentences = prose(page[1])
    assert len(sentences) > 20
    assert text_rule_breaks(sentences) == []
    cells = re.findall(r"<td[^>]*>(.*?)</td>", page[1], flags=re.S)
    assert not [c for c in cells if re.search(r"[\[{(]'|\{-?\d+: |`", c)]       # tables too: no reprs


def test_the_verdict_and_design_sentences_follow_the_text_rules():
    """The Monte Carlo verdict of the reported case (a warning, fallbacks by detail) and the
    design's warning, which the page quotes, without running a campaign."""
    from pacgen.analysis import mc_report
    from pacgen.analysis import statistics as S
    from pacgen.design import reference_risk, reference_risk_lines

    rng = np.random.default_rng(0)
    violated = np.zeros((300, 31, 1), bool)
    for k in range(1, 31):
        violated[rng.choice(300, 44 if k == 30 else 40, replace=False), k, 0] = True
    status = np.where(rng.random((300, 30)) < 0.1, -5, 0)
    detail = np.where(status < 0, rng.integers(1, 5, size=status.shape), 0)
    s = S.summarize(violated, 0.1, status, detail=detail)
    lines = mc_report.verdict_lines(s) + reference_risk_lines(reference_risk(spec.load("tests/specs/cart3.toml")))
    assert any(line.startswith("WARNING") for line in lines)
    sentences = [x for line in lines for x in re.split(r"(?<=[.!?])\s+(?=[A-Z])", line)]
    assert text_rule_breaks(sentences) == []


def test_the_design_section_gives_each_failing_condition_its_remedy():
    """The report's certificate table has a remedy column: the computed estimator gain for the
    Kalman example, whose (23a)/(23b) fail, and nothing for a certified design."""
    body, _, check = report.design_section(spec.load("paper_kalman"), "paper_kalman")
    assert not check.passed and "remedy (computed)" in body and "estimator.L = [[" in body
    body, _, check = report.design_section(spec.load("paper_input"), "paper_input")
    assert check.passed and "estimator.L = [[" not in body
