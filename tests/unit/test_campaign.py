"""Campaign files, paths into the scenario, the runs and their keys, the table and summary.

No Dask here (tests/integration/test_campaign_dask.py runs the engine): the
loader's refusals name their key, the expansion order and the Monte-Carlo
draws are fixed by the seed, the table is byte-identical whatever order the
results come in, and a run's key changes with what it flies.
"""

from __future__ import annotations

import math
import textwrap
import tomllib
from pathlib import Path

import pytest

from mavform.campaign.engine import RunTask, e2e_options, execute_run
from mavform.campaign.grid import draw_samples, expand, run_key
from mavform.campaign.loader import CampaignError, parse_campaign
from mavform.campaign.paths import PathError, dump_toml, set_path
from mavform.campaign.spec import CRITERIA, RUN_KEYS, RunSettings
from mavform.campaign.summary import build_summary
from mavform.campaign.table import (
    flatten_metrics,
    metric_columns,
    render_table,
    table_columns,
    table_row,
)
from mavform.scenario.loader import (
    list_bundled,
    load_scenario,
    parse_scenario,
    read_scenario_text,
    scenario_from_dict,
)

BASE = """
[campaign]
name = "fault-sweep"
scenario = "paper-s2"
seed = 7

[set]
"scenario.duration_s" = 12.0

[[axis]]
key = "fault[0].stuck_deg"
values = [10.0, 20.0, 30.0]

[[axis]]
key = "avoidance.enabled"
values = [true, false]

[[random]]
key = "fault[0].at_s"
uniform = [2.0, 8.0]
samples = 4

[criteria]
min_separation_m = 50.0
final_error_m = 2.0
fault_recovered = true
"""


def campaign(text: str = BASE) -> object:
    return parse_campaign(textwrap.dedent(text))


def refused(text: str) -> str:
    with pytest.raises(CampaignError) as info:
        parse_campaign(textwrap.dedent(text))
    message = str(info.value)
    assert "\n" not in message
    return message


def with_lines(*lines: str, base: str = BASE) -> str:
    return base + "\n" + "\n".join(lines) + "\n"


# --- paths ----------------------------------------------------------------


def test_paths_set_values_on_a_copy_and_dump_round_trips_every_bundled_scenario() -> None:
    for name in list_bundled():
        data = tomllib.loads(read_scenario_text(name)[0])
        assert tomllib.loads(dump_toml(data)) == data
    data = tomllib.loads(read_scenario_text("paper-s1")[0])
    edited = set_path(data, "obstacle[0].velocity.east_mps", 3.25)
    assert edited["obstacle"][0]["velocity"]["east_mps"] == 3.25
    assert data["obstacle"][0]["velocity"]["east_mps"] == -5.0  # the base is untouched
    assert set_path(data, "avoidance.impedance.k_i", 2.0)["avoidance"]["impedance"]["k_i"] == 2.0
    scenario = parse_scenario(dump_toml(edited))
    assert scenario.obstacles[0].east_mps == 3.25


@pytest.mark.parametrize(
    ("path", "needle"),
    [
        ("fault[0].stuck_deg", "no [[fault]] entries"),
        ("follower[5].slot.lateral_m", "no follower[5] (it has 2 [[follower]])"),
        ("follower.sysid", "array of tables: index it (follower[0])"),
        ("leader.start", "is a table, not a value"),
        ("follower[0]", "must end in a key"),
        ("leader..sysid", "is not a name"),
    ],
)
def test_bad_paths_say_why(path: str, needle: str) -> None:
    data = tomllib.loads(read_scenario_text("paper-s1")[0])
    with pytest.raises(PathError, match=r".*") as info:
        set_path(data, path, 1.0)
    assert needle in str(info.value)


# --- the loader -----------------------------------------------------------


def test_a_campaign_of_the_issue_loads() -> None:
    spec = campaign()
    assert spec.name == "fault-sweep" and spec.mode == "inprocess" and spec.seed == 7
    assert spec.axis_keys == ("fault[0].stuck_deg", "avoidance.enabled", "fault[0].at_s")
    assert spec.samples == 4 and spec.grid_points == 6 and spec.run_count == 24
    assert spec.scenario_data["scenario"]["duration_s"] == 12.0
    assert dict(spec.criteria) == {
        "min_separation_m": 50.0,
        "final_error_m": 2.0,
        "fault_recovered": True,
    }


@pytest.mark.parametrize(
    ("text", "start"),
    [
        (with_lines("[extra]", "x = 1"), "extra: unknown key"),
        (BASE.replace("seed = 7", "seed = 7\nsede = 1"), "campaign.sede: unknown key"),
        (
            BASE.replace('"fault[0].stuck_deg"', '"fault[1].stuck_deg"'),
            "axis[0].values[0]: fault[1].stuck_deg: the scenario has no fault[1]",
        ),
        (
            BASE.replace("[10.0, 20.0, 30.0]", "[10.0, 50.0]"),
            "axis[0].values[1]: fault[0].stuck_deg: must be at most 45.0, got 50.0",
        ),
        (
            BASE.replace('"avoidance.enabled"', '"avoidance.enabld"'),
            "axis[1].values[0]: avoidance.enabld: unknown key",
        ),
        (
            BASE.replace('"fault[0].at_s"', '"obstacle[0].velocity.east_mps"'),
            "random[0].uniform[0]: obstacle[0].velocity.east_mps: the scenario has no [[obstacle]]",
        ),
        (BASE.replace("[true, false]", "[true, true]"), "axis[1].values[1]: True is listed twice"),
        (BASE.replace("[true, false]", "[]"), "axis[1].values: expected a non-empty array"),
        (
            BASE.replace("uniform = [2.0, 8.0]", "uniform = [8.0, 2.0]"),
            "random[0].uniform: the low end must be below the high end",
        ),
        (
            BASE.replace("uniform = [2.0, 8.0]", "uniform = [2.0, 8.0]\nnormal = [1.0, 2.0]"),
            "random[0].key: give exactly one of",
        ),
        (BASE.replace("samples = 4", ""), "random[0].samples: missing"),
        (
            BASE.replace('mode = "inprocess"', "").replace("seed = 7", 'seed = 7\nmode = "batch"'),
            "campaign.mode: must be inprocess or e2e",
        ),
        (BASE.replace('"paper-s2"', '"paper-s9"'), "campaign.scenario: paper-s9: no such scenario"),
        (
            BASE.replace('"scenario.duration_s" = 12.0', '"scenario.duration_s" = -1.0'),
            "set: scenario.duration_s: must be greater than 0.0",
        ),
        (
            with_lines("[[axis]]", 'key = "run.no_ftcc"', "values = [true]"),
            "axis[2].key: unknown option run.no_ftcc (known: run.no_avoidance, run.no_ftc",
        ),
        (
            with_lines("[[axis]]", 'key = "run.link_loss"', "values = [0.1]"),
            "axis[2].values[0]: run.link_loss needs mode = 'e2e'",
        ),
        (with_lines("[run]", "no_ftc = 1"), "run.no_ftc: run.no_ftc: expected true or false"),
        (
            BASE.replace("final_error_m = 2.0", "final_error_m = -2.0"),
            "criteria.final_error_m: must be at least 0.0",
        ),
        (
            BASE.replace("final_error_m = 2.0", "final_err_m = 2.0"),
            "criteria.final_err_m: unknown key",
        ),
        (
            with_lines("[figures]", 'heatmap = ["fault[0].stuck_deg", "x"]'),
            "figures.heatmap: 'x' is not an axis",
        ),
        (with_lines("[figures]", 'metric = "speed"'), "figures.metric: 'speed' is not a runs.csv"),
        (
            with_lines("[[axis]]", 'key = "fault[0].stuck_deg"', "values = [1.0]"),
            "fault[0].stuck_deg: is an axis twice",
        ),
        ("[campaign]\nname = 'x'\n", "campaign.scenario: missing (required)"),
        ("campaign = 1", "campaign: expected a table"),
        ("[campaign\n", "<string>: not valid TOML"),
    ],
)
def test_bad_campaigns_are_refused_naming_the_key(text: str, start: str) -> None:
    assert refused(text).startswith(start)


def test_run_options_link_keys_need_e2e_and_check_their_range() -> None:
    e2e = BASE.replace("seed = 7", 'seed = 7\nmode = "e2e"')
    spec = parse_campaign(
        with_lines("[[axis]]", 'key = "run.link_loss"', "values = [0.0, 0.2]", base=e2e)
    )
    assert spec.axes[-1].values == (0.0, 0.2)
    message = refused(with_lines("[[axis]]", 'key = "run.link_loss"', "values = [1.5]", base=e2e))
    assert message == "axis[2].values[0]: run.link_loss: must be a probability in [0, 1], got 1.5"
    message = refused(with_lines("[run]", 'profile = "attitud"', base=e2e))
    assert message.startswith("run.profile: run.profile: must be velocity or attitude")


def test_a_scenario_path_is_relative_to_the_campaign_file(tmp_path: Path) -> None:
    from mavform.campaign.loader import load_campaign

    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mine.toml").write_text(read_scenario_text("paper-s1")[0])
    camp = tmp_path / "c.toml"
    camp.write_text('[campaign]\nname = "x"\nscenario = "sub/mine.toml"\n')
    spec = load_campaign(camp)
    assert spec.scenario_data["scenario"]["name"] == "paper-s1"


def test_every_run_key_and_criterion_is_documented() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "campaigns.md").read_text()
    for name in RUN_KEYS:
        assert f"`run.{name}`" in doc, name
    for name in CRITERIA:
        assert f"`{name}`" in doc, name


# --- the runs ---------------------------------------------------------------


def test_runs_are_the_grid_times_the_samples_in_documented_order() -> None:
    spec = campaign()
    runs = expand(spec)
    assert [r.index for r in runs] == list(range(24))
    first = dict(runs[0].values)
    assert first["fault[0].stuck_deg"] == 10.0 and first["avoidance.enabled"] is True
    assert dict(runs[4].values)["avoidance.enabled"] is False  # samples innermost
    assert dict(runs[8].values)["fault[0].stuck_deg"] == 20.0  # first axis slowest
    at = [dict(r.values)["fault[0].at_s"] for r in runs]
    assert at[:4] == at[4:8] == at[20:24]  # sample k is the same on every grid point
    assert all(2.0 <= a <= 8.0 for a in at) and len(set(at[:4])) == 4
    scenario = parse_scenario(runs[5].scenario_text)
    assert scenario.faults[0].stuck_deg == 10.0 and not scenario.avoidance.enabled
    assert scenario.faults[0].at_s == at[5] and scenario.info.duration_s == 12.0


def test_draws_follow_the_seed_and_earlier_axes_keep_theirs() -> None:
    a = draw_samples(campaign())
    assert a == draw_samples(campaign())
    assert a != draw_samples(campaign(BASE.replace("seed = 7", "seed = 8")))
    more = with_lines("[[random]]", 'key = "scenario.seed"', "integers = [0, 1000]")
    b = draw_samples(campaign(more))
    assert [s[0] for s in b] == [s[0] for s in a]
    assert all(isinstance(s[1], int) and 0 <= s[1] <= 1000 for s in b)


def test_a_combination_the_scenario_refuses_names_the_run() -> None:
    # Each value alone is fine on the base (d_max 300 m); 150 m inside 120 m is not.
    text = """
    [campaign]
    name = "joint"
    scenario = "paper-s1"

    [set]
    "avoidance.d_max_m" = 300.0

    [[axis]]
    key = "avoidance.d_max_m"
    values = [300.0, 120.0]

    [[axis]]
    key = "avoidance.d_min_m"
    values = [50.0, 150.0]
    """
    spec = parse_campaign(textwrap.dedent(text))
    with pytest.raises(CampaignError) as info:
        expand(spec)
    assert str(info.value) == (
        "run 3 (avoidance.d_max_m = 120.0, avoidance.d_min_m = 150.0): "
        "avoidance.d_min_m: must be less than avoidance.d_max_m (120.0)"
    )
    message = refused(text.replace("[50.0, 150.0]", "[50.0, 350.0]"))
    assert message.startswith("axis[1].values[1]: avoidance.d_min_m: must be less than")


def test_run_keys_change_with_what_a_run_flies() -> None:
    runs = expand(campaign())
    assert len({r.key for r in runs}) == len(runs)
    assert [r.key for r in runs] == [r.key for r in expand(campaign())]
    text = runs[0].scenario_text
    assert run_key(text, RunSettings(), "inprocess") != run_key(
        text, RunSettings().with_value("no_ftc", True), "inprocess"
    )
    assert run_key(text, RunSettings(), "inprocess") != run_key(text, RunSettings(), "e2e")
    assert run_key(text, RunSettings(), "inprocess") != run_key(
        text + "\n", RunSettings(), "inprocess"
    )


def test_run_options_reach_the_run_settings() -> None:
    spec = campaign(with_lines("[[axis]]", 'key = "run.no_ftc"', "values = [false, true]"))
    runs = expand(spec)
    assert [r.settings.run_options()["ftc"] for r in runs[: 2 * 4 : 4]] == [True, False]
    assert runs[0].settings == RunSettings() and runs[4].settings.as_dict() == {"no_ftc": True}
    assert RunSettings().with_value("no_ftc", True).with_value("no_ftc", False) == RunSettings()


def test_an_end_to_end_run_writes_only_what_its_metrics_need() -> None:
    # Its directory is deleted once metrics.json is read: no figures, no tlogs; the
    # campaign's own settings still reach it.
    runs = expand(campaign())
    settings = RunSettings().with_value("no_ftc", True)
    options = e2e_options(RunTask(0, runs[0].key, "e2e", runs[0].scenario_text, settings, 60.0))
    assert options.tlogs is False and options.make_plots is False
    assert options.lockstep and options.ftc is False


def test_a_user_law_that_cannot_be_imported_is_refused_before_any_run() -> None:
    text = with_lines("[[axis]]", 'key = "law.class"', 'values = ["paper", "no_such_module:Law"]')
    with pytest.raises(CampaignError) as info:
        expand(campaign(text))
    assert "law.class: cannot import 'no_such_module'" in str(info.value)


# --- a run, the table, the summary -------------------------------------------


def test_execute_run_flies_in_process_and_returns_its_errors() -> None:
    runs = expand(campaign())
    task = RunTask(
        runs[0].index, runs[0].key, "inprocess", runs[0].scenario_text, RunSettings(), 60.0
    )
    result = execute_run(task)
    assert result["error"] == "" and result["metrics"]["duration_s"] == pytest.approx(12.0)
    bad = RunTask(1, "k", "inprocess", "[scenario]\nname = 1\n", RunSettings(), 60.0)
    assert execute_run(bad)["error"].startswith("ScenarioError: scenario.name: expected a string")

    class Clock:  # every reading one minute later: the first tick is already late
        t = 0.0

        def monotonic_s(self) -> float:
            self.t += 60.0
            return self.t

    late = execute_run(task, clock=Clock())
    assert late["metrics"] is None and late["error"].startswith("timeout: stopped after 60 s")


def test_run_pipeline_reaches_an_in_process_run() -> None:
    """``run.pipeline`` flies the setpoints one tick later in-process too: the metrics move."""
    runs = expand(campaign())
    piped = RunSettings().with_value("pipeline", True)
    assert piped.run_options()["pipeline"] is True
    assert RunSettings().run_options()["pipeline"] is False
    results = [
        execute_run(RunTask(0, runs[0].key, "inprocess", runs[0].scenario_text, s, 60.0))
        for s in (RunSettings(), piped)
    ]
    assert [r["error"] for r in results] == ["", ""]
    plain, delayed = (r["metrics"]["followers"] for r in results)
    assert plain != delayed
    for sid, f in plain.items():  # one tick of delay (measured: 1.4 and 2.0 mm at the end)
        assert abs(delayed[sid]["final_e_l_m"] - f["final_e_l_m"]) < 0.02, (sid, f, delayed[sid])


def fake_metrics(sep: float, final: float, recovered: float | None) -> dict[str, object]:
    return {
        "duration_s": 12.0,
        "wall_s": 0.5,
        "min_separation_m": {"uav_uav": sep, "uav_obstacle": None},
        "followers": {
            "2": {"max_abs_e_f_m": 1.0, "max_abs_e_l_m": 2.0, "final_e_f_m": final,
                  "final_e_l_m": 0.0, "rms_e_last_50s_m": 0.5},
            "3": {"max_abs_e_f_m": 1.0, "max_abs_e_l_m": 2.0, "final_e_f_m": 0.0,
                  "final_e_l_m": 0.0, "rms_e_last_50s_m": 0.5},
        },
        "avoidance": [],
        "faults": [{"sysid": 3, "at_s": 5.0, "actuator": "aileron", "stuck_deg": 20.0,
                    "max_deviation_m": 1.2, "recovered_at_s": recovered}],
        "vehicles_lost": [],
    }  # fmt: skip


def test_criteria_judge_the_metrics() -> None:
    ok = fake_metrics(141.0, 0.3, 5.0)
    assert all(c.check(ok, 50.0 if c.kind is float else True) for c in CRITERIA.values())
    assert not CRITERIA["min_separation_m"].check(fake_metrics(40.0, 0.3, 5.0), 50.0)
    assert not CRITERIA["final_error_m"].check(fake_metrics(141.0, 3.0, 5.0), 2.0)
    assert not CRITERIA["fault_recovered"].check(fake_metrics(141.0, 0.3, None), True)
    assert not CRITERIA["recovery_time_s"].check(fake_metrics(141.0, 0.3, 40.0), 30.0)


def test_the_table_is_the_same_bytes_whatever_order_results_arrive_in() -> None:
    spec = campaign()
    runs = expand(spec)
    scenario = scenario_from_dict(spec.scenario_data)
    columns = table_columns(spec, scenario)
    results = [
        {"metrics": fake_metrics(100.0 + r.index, 0.1 * r.index, 5.0), "error": ""} for r in runs
    ]
    results[3] = {"metrics": None, "error": "KilledWorker: worker died 3 times"}
    rows = [table_row(spec, r, res) for r, res in zip(runs, results, strict=True)]
    text = render_table(columns, rows)
    assert render_table(columns, list(reversed(rows))) == text
    lines = text.splitlines()
    assert lines[0].split(",")[:4] == [
        "index",
        "fault[0].stuck_deg",
        "avoidance.enabled",
        "fault[0].at_s",
    ]
    assert lines[0].endswith(
        ",pass.min_separation_m,pass.final_error_m,pass.fault_recovered,pass,error"
    )
    assert len(lines) == 25
    row3 = lines[4]
    assert row3.startswith("3,10.0,true,") and row3.endswith(
        ",false,KilledWorker: worker died 3 times"
    )
    header = lines[0].split(",")
    cells = lines[1].split(",")
    assert "wall_s" not in header and "realtime_factor" not in header  # they vary by machine
    assert float(cells[header.index("min_separation_m")]) == 100.0
    assert cells[header.index("pass")] == "true"
    assert set(metric_columns(scenario)) <= set(header)
    assert set(flatten_metrics(results[0]["metrics"])) >= set(metric_columns(scenario))


def test_summary_counts_per_axis_value_and_lists_the_worst_first() -> None:
    spec = campaign()
    runs = expand(spec)
    results = []
    for r in runs:
        values = dict(r.values)
        sep = (
            30.0
            if values["avoidance.enabled"] is False and values["fault[0].stuck_deg"] == 30.0
            else 141.0
        )
        results.append({"metrics": fake_metrics(sep - 0.1 * r.index, 0.3, 5.0), "error": ""})
    results[0] = {"metrics": None, "error": "timeout: stopped after 600 s of wall time"}
    rows = [table_row(spec, r, res) for r, res in zip(runs, results, strict=True)]
    s = build_summary(spec, rows)
    assert (s["runs"], s["errors"], s["passed"], s["failed"]) == (24, 1, 19, 5)
    assert s["pass_rate"] == pytest.approx(19 / 24)
    by_value = {g["value"]: g for g in s["per_axis"]["avoidance.enabled"]}
    assert by_value[True]["passed"] == 11 and by_value[False]["passed"] == 8
    assert s["criteria"]["min_separation_m"]["runs"] == 23
    bins = s["per_axis"]["fault[0].at_s"]
    assert sum(b["runs"] for b in bins) == 24
    assert s["worst"][0]["index"] == 0 and s["worst"][0]["error"].startswith("timeout")
    assert [w["index"] for w in s["worst"][1:5]] == [23, 22, 21, 20]
    assert math.isclose(s["metrics"]["min_separation_m"]["min"], 30.0 - 2.3)


def test_bundled_scenario_still_loads_with_its_law_default() -> None:
    assert load_scenario("paper-s1").law.is_paper


def test_the_example_campaign_loads_and_expands(monkeypatch: pytest.MonkeyPatch) -> None:
    from mavform.campaign.loader import load_campaign

    root = Path(__file__).resolve().parents[2]
    monkeypatch.syspath_prepend(str(root / "examples"))  # the user's law, as its workers see it
    spec = load_campaign(root / "examples" / "compare-laws.toml")
    runs = expand(spec)
    assert len(runs) == 20
    assert {parse_scenario(r.scenario_text).law.class_path for r in runs} == {
        "paper",
        "proportional_law:ProportionalLaw",
    }


def test_every_row_falls_in_one_heat_map_cell_also_for_a_random_axis(tmp_path: Path) -> None:
    from mavform.campaign.figures import _categories, write_figures

    spec = campaign()
    runs = expand(spec)
    rows = [
        table_row(spec, r, {"metrics": fake_metrics(141.0, 0.3, 5.0), "error": ""}) for r in runs
    ]
    for key in spec.axis_keys:
        _labels, tests = _categories(spec, key, rows)
        assert all(sum(1 for t in tests if t(row)) == 1 for row in rows), key
    written = write_figures(spec, rows, tmp_path / "figures")
    assert [p.name for p in written] == ["heatmap.png", "min_separation.png", "formation_error.png"]
    assert all(p.stat().st_size > 1000 for p in written)
