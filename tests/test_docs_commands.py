"""Every shell command in README.md and docs/*.md is run by a test, and the pages hold together.

The commands are the lines of the fenced ```sh / ```bash blocks (a trailing backslash continues a line,
``#`` starts a comment, a trailing ``&`` and a ``.venv/bin/`` prefix are dropped). Each one must have an
entry in ``COVERAGE`` naming the test that runs it and how. A block that cannot run in the test suite
(hardware, systemd, root, a Ray cluster, installing packages) has ``<!-- not run: REASON -->`` on the line
above it; that marker is the only way out. Every other fenced block must say what it is (``text``,
``toml``, ``python``, ``json``), and a ``text`` block must not hold commands: a bare or mislabelled block
could hide a command from this check.
"""

from __future__ import annotations

import ast
import re
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN_LANGS = {"sh", "bash"}
OTHER_LANGS = {"text", "toml", "python", "json"}
NOT_RUN = re.compile(r"^<!--\s*not run:\s*(\S.*?)\s*-->$")
README_MAX_LINES = 300


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    lang: str
    body: str
    not_run: str | None


@dataclass(frozen=True)
class Cover:
    test: str  # tests/FILE.py::TEST (parametrised tests without their ids)
    how: str   # "as documented", or what differs from the documented command and why


def blocks(page: Path) -> list[Block]:
    out: list[Block] = []
    lines = page.read_text().splitlines()
    i = 0
    while i < len(lines):
        s = lines[i].strip()
        if s.startswith("```"):
            indent = len(lines[i]) - len(lines[i].lstrip())
            lang, start, body = s[3:].strip(), i + 1, []
            i += 1
            while i < len(lines) and lines[i].strip() != "```":
                body.append(lines[i][indent:])
                i += 1
            prev = next((lines[k].strip() for k in range(start - 2, -1, -1) if lines[k].strip()), "")
            m = NOT_RUN.match(prev)
            out.append(Block(str(page.relative_to(ROOT)), start, lang, "\n".join(body),
                             m.group(1) if m else None))
        i += 1
    return out


def normalise(cmd: str) -> str:
    toks = shlex.split(cmd, comments=True)
    if toks and toks[-1] == "&":
        toks.pop()
    if toks and toks[0].startswith(".venv/bin/"):
        toks[0] = toks[0][len(".venv/bin/"):]
    return " ".join(toks)


def commands(body: str) -> list[str]:
    out, cur = [], ""
    for raw in body.splitlines():
        line = raw.rstrip()
        if line.endswith("\\"):
            cur += line[:-1] + " "
            continue
        norm = normalise(cur + line)
        cur = ""
        if norm:
            out.append(norm)
    return out


ALL_BLOCKS = [b for p in PAGES for b in blocks(p)]


def documented() -> dict[str, list[str]]:
    """Normalised command -> where it is documented, for the blocks that must run."""
    out: dict[str, list[str]] = {}
    for b in ALL_BLOCKS:
        if b.lang in RUN_LANGS and b.not_run is None:
            for c in commands(b.body):
                out.setdefault(c, []).append(f"{b.page}:{b.line}")
    return out


RX = "tests/test_readme_examples.py"
MISSION_CLI = "tests/test_mission_cli.py::test_mission_cli_against_a_service_without_autopilot"
MISSION_HOW = ("against `companion run` with a config of its own (free port, socket, log dir), "
               "--config/--socket naming its socket; a landing through the service: test_service_loopback")
CAMPAIGN_HOW = "the same command with --runs 1 (a 1000-run campaign takes minutes of CPU)"
FLY = f"{RX}::test_sitl_fly_lockstep"
AS_DOCUMENTED = "as documented"
QPB = "tests/test_qp_solvers_bench.py::test_qp_solvers_bench_records_replays_and_plots"
QPB_HOW = ("with --n 10 --campaign-runs 0 --easy 2 --hard 2 and scratch paths: Sim A and B at N = 10 only "
           "(the documented run flies 20 landings, minutes)")
INVARIANT = "tests/test_behaviour_invariant.py::test_record_twice_is_identical_and_compare_finds_a_change"
CAL = "tests/test_camera_calibration.py"
LENS_LANDING = ("tests/test_lens_landing.py::"
                "test_distorted_camera_lands_sim_a_with_its_calibration_and_is_worse_without")
PADS = "tests/test_apriltag_pad.py"
PADS_HOW = "as documented, through bash in a scratch directory with the repository's config/ linked in"

# Normalised documented command -> the test that runs it. Tests in test_readme_examples.py that say
# "as documented" run the very string, through bash, in a scratch directory with the repo's config/.
COVERAGE: dict[str, Cover] = {
    # set-up and benchmarks
    "make demo": Cover("tests/test_demo.py::test_demo_lands_through_the_service_and_reports_from_its_logs",
                       "runs the recipe's `python -m sitl.demo` (with --json and a scratch --workdir); "
                       f"the recipe itself: {RX}::test_make_targets"),
    "make test": Cover(f"{RX}::test_make_targets",
                       "the recipe runs this suite (.ci/run runs `make test`); checked: it bootstraps .venv "
                       "from pyproject.toml and runs pytest"),
    "make bench": Cover(f"{RX}::test_make_targets",
                        "the recipe and `python -m bench.run --help`; the benchmarks themselves take minutes "
                        "and their figures are never asserted"),
    "companion --help": Cover(f"{RX}::test_help", "as documented (the venv's console script)"),
    "python -m sitl.demo --help": Cover("tests/test_demo.py::test_demo_help", "as documented"),
    "python -m sitl.demo --workdir demo-run": Cover(
        "tests/test_demo.py::test_demo_lands_through_the_service_and_reports_from_its_logs",
        "with a scratch --workdir and --json"),
    "python -m bench.run --json docs/results.json": Cover(
        "tests/test_results_page.py::test_bench_run_writes_the_json_the_page_is_made_from",
        "with --quick --only 'physics 1 kHz: real' and a scratch --json (the whole run takes 15-20 min)"),
    "python tools/results_page.py docs/results.json --campaign docs/campaign/*.json --out docs/results.md":
        Cover("tests/test_results_page.py::test_results_page_is_generated_from_the_committed_run",
              "with --out a scratch file, compared with docs/results.md"),
    "python -m bench.tradeoff --runs 200 --seed 0 --plot runs/bench/tradeoff.png "
    "--json runs/bench/tradeoff.json": Cover(
        "tests/test_tradeoff_bench.py::test_two_weights_two_runs_table_front_and_plot",
        "bench.tradeoff.run with 2 weights x 2 runs and a scratch plot (the documented run: ~10 min)"),
    "python -m bench.gate_tradeoff 200": Cover(f"{RX}::test_gate_tradeoff_with_fewer_runs",
                                               "with 1 run per option instead of 200 (minutes of CPU)"),
    "python -m bench.qp_solvers --plot runs/bench/qp_solvers.png": Cover(QPB, QPB_HOW),
    "python -m bench.qp_solvers --record runs/qps": Cover(QPB, QPB_HOW),
    "python -m bench.qp_solvers --replay runs/qps --plot runs/bench/qp_solvers.png": Cover(QPB, QPB_HOW),
    "python -m bench.mpc_scaling --plot runs/bench/mpc_scaling.png": Cover(
        "tests/test_qp_solvers_bench.py::test_mpc_scaling_bench_runs_and_plots",
        "with --n 10,20 and a scratch plot path (N = 80-160 take minutes)"),
    "python -m bench.replan_closed_loop": Cover(
        "tests/test_replan_closed_loop_bench.py::"
        "test_the_closed_loop_bench_times_every_replan_of_both_configs_and_unhooks_the_planner",
        "seed 1 only, two repeats (the documented three seeds and three repeats: about 70 s)"),
    # the SITL
    "sitl run hover": Cover(f"{RX}::test_sitl_run_serves_until_interrupted",
                            "as documented on free ports (the defaults may be taken on a shared machine)"),
    "sitl run sim_a_straight --seed 3 --controller pid": Cover(
        f"{RX}::test_sitl_run_serves_until_interrupted", "as documented on free ports"),
    "sitl run sim_a_straight --seed 1": Cover(f"{RX}::test_sitl_run_serves_until_interrupted",
                                              "as documented on free ports"),
    "sitl run sim_a_straight --api-port 14541": Cover(f"{RX}::test_sitl_run_serves_until_interrupted",
                                                      "as documented on free ports"),
    "sitl run sim_a_straight --camera-port 8080": Cover(f"{RX}::test_sitl_run_serves_until_interrupted",
                                                        "as documented on free ports (camera: port 0)"),
    "sitl run --help": Cover(f"{RX}::test_help", "as documented"),
    "sitl run hover --signing-key key": Cover(
        "tests/test_signing.py::test_sitl_run_with_signing_key_over_udp",
        "with a test key, free ports and --duration 8"),
    # landings
    "sitl fly sim_a_straight --report report.json --plots figs/": Cover(FLY, AS_DOCUMENTED),
    "sitl fly sim_b_figure_eight --seed 4 --dgps-only": Cover(FLY, AS_DOCUMENTED),
    "sitl fly sim_a_straight --guidance mpc_fixed_h --dgps-only": Cover(FLY, AS_DOCUMENTED),
    "sitl fly sim_a_straight --guidance baseline --dgps-only": Cover(FLY, AS_DOCUMENTED),
    "sitl fly sim_b_figure_eight --seed 2": Cover(FLY, AS_DOCUMENTED),
    "sitl fly sim_a_straight --realtime": Cover(
        "tests/test_landing.py::test_paper_simulation_flies_the_whole_mission_over_realtime_udp",
        "calls fly_realtime, which is what `sitl fly --realtime` runs (seed 1); not through the CLI parser"),
    "sitl fly sim_a_straight --realtime --vision": Cover(
        "tests/test_vision_realtime.py::test_sim_a_lands_on_the_camera_stream_in_real_time",
        "calls fly_realtime(vision=True), what `sitl fly --realtime --vision` runs (seed 1)"),
    "sitl fly --help": Cover(f"{RX}::test_help", "as documented"),
    "sitl fly sim_a_straight --dgps-only --config config/companion.toml": Cover(
        "tests/test_sitl_config.py::test_fly_with_the_shipped_config_and_with_a_changed_guidance_key",
        "as documented from the repository root, its report compared with the one without --config"),
    # faults and campaigns
    "sitl proxy --listen 127.0.0.1:14542 --companion 127.0.0.1:14540 --upstream 127.0.0.1:14541 --to "
    "127.0.0.1:14580 --loss 0.1 --latency-ms 20 --jitter-ms 5 --reorder 0.02 --duplicate 0.05 --seed 1":
        Cover(f"{RX}::test_sitl_proxy_as_documented", "as documented on free ports, with --duration 2"),
    "sitl proxy --help": Cover(f"{RX}::test_help", "as documented"),
    "sitl campaign campaign_ab --runs 1000 --seed 0 --out runs/ab": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 0 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 1000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 7000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 10000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 20000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 30000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 40000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 50000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 50000 --workers 2 "
    "--config config/companion_fast_approach.toml": Cover(f"{RX}::test_sitl_campaign_with_fewer_runs",
                                                           CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 60000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 60000 --workers 2 "
    "--config config/companion_per_axis_approach.toml": Cover(f"{RX}::test_sitl_campaign_with_fewer_runs",
                                                               CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 70000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 80000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 90000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 100000 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_envelope --runs 300 --seed 0 --workers 2": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 1000 --seed 0 --ray local": Cover(
        "tests/test_campaign.py::test_campaign_on_a_local_ray_instance",
        "run_campaign(ray_address='local'), what --ray local runs, with 2 runs"),
    "sitl campaign campaign_ab --replay 417": Cover(f"{RX}::test_sitl_campaign_replay", "as documented"),
    "sitl campaign campaign_road --runs 300 --seed 0 --workers 2 --config config/companion_road.toml": Cover(
        f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_road --runs 300 --seed 1000 --workers 2 --config config/companion_road.toml":
        Cover(f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_road --runs 300 --seed 2000 --workers 2 --config config/companion_road.toml":
        Cover(f"{RX}::test_sitl_campaign_with_fewer_runs", CAMPAIGN_HOW),
    "sitl campaign campaign_ab --runs 200 --seed 0 --config config/companion.toml --out runs/tuned": Cover(
        "tests/test_sitl_config.py::test_the_documented_campaign_with_a_config",
        "with --runs 1 and --no-plots (200 runs take minutes of CPU), in a scratch directory with a copy of "
        "config/companion.toml"),
    # the operator
    "companion config check config/companion.toml": Cover(f"{RX}::test_config_check_of_the_shipped_config",
                                                          "as documented"),
    "companion config check config/companion_road.toml": Cover(
        "tests/test_vehicle_spec.py::test_the_documented_road_commands",
        "as documented from the repository root, as `python -m companion`"),
    "sitl fly road_30 --config config/companion_road.toml": Cover(
        "tests/test_vehicle_spec.py::test_the_documented_road_commands",
        "as documented from the repository root, as `python -m sitl`, with --report"),
    "companion run --config config/companion.toml": Cover(MISSION_CLI, MISSION_HOW),
    "companion run --config c.toml": Cover(MISSION_CLI, "as documented: its config is c.toml (no camera; "
                                           "the camera source: test_vision_realtime)"),
    "companion mission status": Cover(MISSION_CLI, MISSION_HOW),
    "companion mission status --json": Cover(MISSION_CLI, MISSION_HOW),
    "companion mission land": Cover(MISSION_CLI, MISSION_HOW),
    "companion mission abort": Cover(MISSION_CLI, MISSION_HOW),
    "companion mission hold": Cover(MISSION_CLI, MISSION_HOW),
    "companion report /var/log/companion": Cover(
        "tests/test_report_logs.py::test_companion_report_cli_json_and_plots",
        "on the logs of a lockstep service flight instead of /var/log/companion"),
    "companion report /var/log/companion --plots figs/ --json": Cover(
        "tests/test_report_logs.py::test_companion_report_cli_json_and_plots",
        "on the logs of a lockstep service flight instead of /var/log/companion"),
    "systemd-analyze verify systemd/*.service": Cover("tests/test_systemd_units.py::test_units_verify_clean",
                                                      "as documented, each unit file named"),
    "mavlogdump.py --types LOCAL_POSITION_NED FLIGHT.tlog": Cover(
        "tests/test_tlog.py::test_mavlogdump_reads_it", "on a tlog the companion's TlogTransport wrote"),
    # vision
    "companion marker --out marker.pdf": Cover(f"{RX}::test_marker", "as documented"),
    "companion marker --out marker.png --dpi 150": Cover(f"{RX}::test_marker", "as documented"),
    "companion detect frame1.png frame2.jpg --json": Cover(f"{RX}::test_detect",
                                                           "as documented, on two rendered views"),
    # camera calibration and lens distortion
    "sitl camera-calibration sim_a_wide_lens --out wide.yaml": Cover(
        f"{CAL}::test_sitl_writes_the_scenario_camera_and_companion_checks_it", AS_DOCUMENTED),
    "companion camera check wide.yaml": Cover(
        f"{CAL}::test_sitl_writes_the_scenario_camera_and_companion_checks_it", AS_DOCUMENTED),
    "companion config check camera.toml": Cover(f"{CAL}::test_config_check_reports_the_camera_model",
                                                "as documented, camera.toml naming a calibration file"),
    "companion camera calibrate views/*.png --board 9x6 --square-m 0.025 --out cam.yaml": Cover(
        f"{CAL}::test_calibrate_recovers_a_known_lens_from_synthetic_chessboard_views",
        "as documented, on 20 chessboard views rendered through a known lens and one view without a board"),
    "sitl fly sim_a_wide_lens --seed 1 --camera-calibration wide.yaml": Cover(LENS_LANDING, AS_DOCUMENTED),
    "sitl fly sim_a_wide_lens --seed 1": Cover(LENS_LANDING, AS_DOCUMENTED),
    "python -m bench.lens_bench --seeds 1 2 3": Cover(
        "tests/test_lens_landing.py::test_lens_bench_prints_its_figures_and_the_machine",
        "with --seeds 1 (each seed flies four vision landings)"),
    "companion marker --marker config/marker_apriltag.toml --out pad.pdf": Cover(
        f"{PADS}::test_documented_pad_printing", PADS_HOW),
    "companion marker --marker config/marker_apriltag.toml --out pad.png --dpi 150": Cover(
        f"{PADS}::test_documented_pad_printing", PADS_HOW),
    "companion detect --marker config/marker_apriltag.toml frame1.png --json": Cover(
        f"{PADS}::test_documented_pad_detection", PADS_HOW + ", on a rendered view of the pad at 10 m"),
    "sitl fly sim_a_straight --vision --marker config/marker_apriltag.toml --seed 1 --report report.json":
        Cover(f"{PADS}::test_vision_landing_on_the_apriltag_pad", PADS_HOW),
    "sitl fly sim_b_figure_eight --vision --marker config/marker_apriltag.toml --seed 1 --report report.json":
        Cover(f"{PADS}::test_vision_landing_on_the_apriltag_pad", PADS_HOW),
    "python -m bench.pad_bench --plot pad_bench.png --json pad_bench.json": Cover(
        f"{PADS}::test_documented_pad_bench",
        "with --quick (every third frame of the approach, 40 still views per set): the full run takes "
        "minutes"),
    # the CPU budget (docs/operator.md, Jetson-class board)
    "python -m bench.cpu_budget --runs 1 --conditions full --weight 0 --json cpu_budget.json": Cover(
        "tests/test_budget_realtime.py::test_the_documented_cpu_budget_bench_on_the_machine_itself",
        "as documented, through bash in a scratch directory (one real-time flight, no root needed)"),
    # security
    "head -c 32 /dev/urandom > key && chmod 600 key": Cover(f"{RX}::test_signing_key_recipe", AS_DOCUMENTED),
    # restructuring without changing behaviour
    "python tools/behaviour_invariant.py record before.json": Cover(
        INVARIANT, "one case (--only sim_a_straight/seed1/dgps --campaign-runs 0) instead of all 132: the "
                   "full record flies every case for minutes"),
    "python tools/behaviour_invariant.py record after.json": Cover(INVARIANT, "as for before.json"),
    "python tools/behaviour_invariant.py compare before.json after.json": Cover(
        INVARIANT, "on those one-case records, identical and then with a tampered digest"),
}


def _test_exists(test: str) -> bool:
    file, _, name = test.partition("::")
    path = ROOT / file
    if not path.is_file():
        return False
    tree = ast.parse(path.read_text())
    return any(isinstance(n, ast.FunctionDef) and n.name == name.split("[")[0] for n in tree.body)


def _string_constants(path: Path) -> set[str]:
    return {n.value for n in ast.walk(ast.parse(path.read_text()))
            if isinstance(n, ast.Constant) and isinstance(n.value, str)}


def test_every_documented_command_is_covered() -> None:
    missing = {c: where for c, where in documented().items() if c not in COVERAGE}
    assert not missing, ("documented commands with no test: add them to COVERAGE, or mark their block "
                         f"'<!-- not run: REASON -->' if they cannot run here: {missing}")


def test_the_coverage_table_has_no_stale_entries() -> None:
    stale = sorted(set(COVERAGE) - set(documented()))
    assert not stale, f"COVERAGE entries no page documents (any more): {stale}"


def test_every_covering_test_exists() -> None:
    absent = {c: v.test for c, v in COVERAGE.items() if not _test_exists(v.test)}
    assert not absent, absent


def test_commands_run_as_documented_appear_verbatim_in_their_runner() -> None:
    """The runners in test_readme_examples.py hold the documented strings themselves, so a changed page
    cannot leave its runner running an old command."""
    consts = _string_constants(ROOT / RX)
    drift = [c for c, v in COVERAGE.items() if v.test.startswith(RX + "::") and c not in consts]
    assert not drift, drift


def test_fenced_blocks_say_what_they_are() -> None:
    bad = [(b.page, b.line, b.lang) for b in ALL_BLOCKS if b.lang not in RUN_LANGS | OTHER_LANGS]
    assert not bad, f"fenced blocks need one of {sorted(RUN_LANGS | OTHER_LANGS)}: {bad}"
    marked_other = [(b.page, b.line) for b in ALL_BLOCKS if b.not_run is not None and b.lang not in RUN_LANGS]
    assert not marked_other, f"the not-run marker belongs above a sh/bash block: {marked_other}"


COMMAND_WORDS = ("sitl", "companion", "make", "sudo", "pip", "python", "python3", "systemctl",
                 "journalctl", "head", "mavproxy.py", "mavlogdump.py", "systemd-analyze")


def test_text_blocks_hold_no_commands() -> None:
    hidden = [(b.page, b.line, line) for b in ALL_BLOCKS if b.lang == "text"
              for line in b.body.splitlines()
              if line.strip().startswith("$ ") or line.strip().split(" ")[0] in COMMAND_WORDS
              or line.strip().startswith(".venv/bin/")]
    assert not hidden, f"commands in text blocks (use sh, and a not-run marker if they cannot run): {hidden}"


def test_not_run_blocks_give_a_reason() -> None:
    for b in ALL_BLOCKS:
        if b.not_run is not None:
            assert len(b.not_run) >= 10, (b.page, b.line, b.not_run)


def test_toml_blocks_parse_and_the_scenario_example_is_the_shipped_file() -> None:
    tomls = [b for b in ALL_BLOCKS if b.lang == "toml"]
    assert tomls
    for b in tomls:
        data = tomllib.loads(b.body)
        if "name" in data:   # a whole scenario file: the one it says it is
            shipped = ROOT / "config" / "scenarios" / f"{data['name']}.toml"
            assert tomllib.loads(shipped.read_text()) == data, (b.page, b.line)


def test_python_blocks_compile() -> None:
    for b in ALL_BLOCKS:
        if b.lang == "python":
            compile(b.body, f"{b.page}:{b.line}", "exec", flags=ast.PyCF_ALLOW_TOP_LEVEL_AWAIT)


def _slug(heading: str) -> str:
    s = heading.strip().lower().replace("`", "")
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6} (.+)$", text, flags=re.M)}


LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")


def test_links_between_the_pages_resolve() -> None:
    broken = []
    for page in PAGES:
        for m in LINK.finditer(page.read_text()):
            target = m.group(1)
            if re.match(r"[a-z]+://", target):
                continue
            file, _, frag = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            rel = dest.relative_to(ROOT).as_posix() if dest.is_relative_to(ROOT) else str(dest)
            if not dest.exists():
                broken.append((page.name, rel))
            elif frag and dest.suffix == ".md" and frag not in _anchors(dest):
                broken.append((page.name, target))
    assert not broken, broken


def test_readme_stays_short() -> None:
    n = len((ROOT / "README.md").read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; the detail belongs in docs/"


@pytest.mark.parametrize("body,expected", [
    ("sitl run hover &   # comment\n", ["sitl run hover"]),
    (".venv/bin/sitl fly x \\\n    --seed 2\n\n", ["sitl fly x --seed 2"]),
    ("pip install -e '.[train]'", ["pip install -e .[train]"]),
])
def test_command_normalisation(body: str, expected: list[str]) -> None:
    assert commands(body) == expected
