"""``spf2 graph``: the plan of a flow (flows.graph) is the graph of stage runs the flow runs.

The plan of SMALL is compared with the stage runs of the session's real run of it (tests/conftest.py), traced
by running the flow again as a cached rerun with a ``call`` that records what each stage run returned and which
earlier results it was given."""

from __future__ import annotations

from flow_config import SMALL
from flow_trace import traced
from spf2_cli import one_line_error, run_spf2

from flows.graph import depths, graph_dot, graph_text, plan_flow
from flows.reproduce import resolve_setting, run_seeded


def test_the_plan_of_a_flow_is_the_graph_of_stage_runs_it_runs(small_run, tmp_path):
    _, store, _ = small_run
    planned = plan_flow("reproduce", "small", SMALL)
    run = resolve_setting("small", SMALL, store, None, str(tmp_path), builds=False)
    assert [(node.stage, node.inputs) for node in planned] == traced(lambda call: run_seeded(run, 1, None, call))
    assert [node.index for node in planned] == list(range(1, len(planned) + 1))
    first, second = planned[:2]
    assert (first.name, second.name) == ("simulate[tiny, 3 drives]", "ingest[#1 (kitti-raw) as tiny-32x512]")
    assert second.inputs == (1,)


def test_the_plan_names_its_layers_and_a_repeated_call_is_one_stage_run():
    seeds = plan_flow("reproduce", "small", SMALL.model_copy(update={"seeds": 2}))
    one = plan_flow("reproduce", "small", SMALL)
    stages = [node.stage for node in seeds]
    # the data stages are one run for both seeds, the seeded ones twice, and one front page over both seeds
    assert stages.count("simulate") == stages.count("ingest") == stages.count("split") == 1
    assert stages.count("train") == 2 and stages.count("seeds-report") == 1
    assert len(seeds) < 2 * len(one)
    layer = depths(one)
    assert layer[1] == 0 and all(layer[node.index] > max(layer[i] for i in node.inputs) for node in one if node.inputs)
    text = graph_text("reproduce", "small", one)
    assert text.splitlines()[0].startswith(f"spf2 reproduce --preset small: {len(one)} stage runs in call order, ")
    assert "#2    ingest[#1 (kitti-raw) as tiny-32x512]" in text and "<- #1\n" in text
    dot = graph_dot("reproduce", "small", one)
    assert dot.startswith('digraph "spf2-reproduce-small" {') and "  n1 -> n2;" in dot
    assert dot.count(" -> ") == sum(len(node.inputs) for node in one)


def test_spf2_graph_prints_and_draws_the_plan_of_a_preset(tmp_path):
    png, dot = tmp_path / "graph.png", tmp_path / "graph.dot"
    result = run_spf2("graph", "--preset", "tiny", "--set", "seeds=1", "--png", str(png), "--dot", str(dot))
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].startswith("spf2 reproduce --preset tiny: ")
    assert any(line.startswith("#1    simulate[tiny, 6 drives]") for line in lines)
    assert any("rank[2 models by validation CD]" in line for line in lines)  # tiny has two SPFNet candidates
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and dot.read_text().startswith("digraph")
    nodes = [line for line in lines if line.startswith("#")]
    assert len(nodes) == int(lines[0].split(": ")[1].split()[0])


def test_spf2_graph_of_an_unknown_flow_is_a_one_line_error():
    assert one_line_error(run_spf2("graph", "--flow", "nope")) == (
        "error: --flow: expected one of reproduce, scaling, retrain, got 'nope'")

