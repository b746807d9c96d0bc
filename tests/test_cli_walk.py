import json

import pytest

from hexdrake.cli import main

WALK_KEYS = {
    "sim_time_s",
    "wall_time_s",
    "real_time_factor",
    "distance_m",
    "path_length_m",
    "mean_speed_mps",
    "yaw_change_rad",
    "fell",
    "min_body_clearance_m",
}


def _last_json(capsys):
    out = capsys.readouterr().out.strip().splitlines()
    return json.loads(out[-1])


def test_walk_json(capsys):
    rc = main(["walk", "--duration", "1.0", "--vx", "0.1", "--json"])
    assert rc == 0
    result = _last_json(capsys)
    assert WALK_KEYS <= set(result)
    assert result["sim_time_s"] == pytest.approx(1.0)
    assert result["fell"] is False
    assert result["terrain"] == "flat"


@pytest.mark.timeout(300)
def test_walk_terrain_seed_and_record(capsys, tmp_path):
    html = tmp_path / "walk.html"
    rc = main(
        [
            "walk",
            "--terrain",
            "blocks",
            "--seed",
            "3",
            "--duration",
            "0.5",
            "--record",
            str(html),
            "--json",
        ]
    )
    assert rc == 0
    result = _last_json(capsys)
    assert result["terrain"] == "blocks" and result["seed"] == 3
    text = html.read_text()
    assert text.startswith("<!DOCTYPE html>") or "<html" in text[:200].lower()
    assert len(text) > 10_000


def test_walk_bad_scenario(capsys):
    assert main(["walk", "--scenario", "no_such_scenario", "--duration", "0.1"]) == 2
    assert "no scenario named" in capsys.readouterr().err


@pytest.mark.needs_graphviz
def test_diagram_svg(tmp_path, capsys):
    out = tmp_path / "diagram.svg"
    assert main(["diagram", "--out", str(out)]) == 0
    svg = out.read_text()
    assert "<svg" in svg and "gait_controller" in svg
    for stage in ("localization", "mapping", "exploration", "following"):  # stage blocks
        assert f">{stage}</text>" in svg, stage


@pytest.mark.timeout(30)
def test_diagram_refuses_a_bad_out_or_depth_before_building(tmp_path, capsys):
    cases = (
        (["--out", str(tmp_path / "no-folder" / "d.svg")], "does not exist"),
        (["--out", str(tmp_path / "d.txt")], "give a .svg, .png or .dot file"),
        (["--out", str(tmp_path / "d.svg"), "--depth", "-1"], "--depth must be 0 or more"),
    )
    for argv, message in cases:
        assert main(["diagram", *argv]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "no-folder").exists()


@pytest.mark.timeout(60)
def test_group_systems_moves_named_nodes_into_labelled_clusters():
    import pydot

    from hexdrake.diagrams.drawing import group_systems

    node = "s{} [shape=none, border=0, label=<\n<TABLE><TR><TD>\n<B>X</B><BR/>\nname={}\n</TD></TR></TABLE>\n>];"
    dot = "\n".join(
        ["digraph g {", "subgraph cluster1 {", node.format(1, "alpha"), node.format(2, "beta"),
         node.format(3, "gamma"), "}", "s1 -> s2;", "}"]
    )  # fmt: skip
    out = group_systems(dot, {"first": ["alpha", "gamma"], "second": ["beta"], "none": ["x"]})
    (graph,) = pydot.graph_from_dot_data(out)
    clusters = graph.get_subgraphs()[0].get_subgraphs()
    labels = {c.get_label(): sorted(n.get_name() for n in c.get_nodes()) for c in clusters}
    assert labels == {"<<B>first</B>>": ["s1", "s3"], "<<B>second</B>>": ["s2"]}
    assert out.count("name=alpha") == 1 and "s1 -> s2;" in out


@pytest.mark.timeout(120)
def test_diagram_without_graphviz_says_how_to_install_it_and_writes_the_dot(
    tmp_path, capsys, monkeypatch
):
    monkeypatch.setenv("PATH", str(tmp_path / "no-binaries-here"))  # no `dot` to be found
    out = tmp_path / "diagram.svg"
    assert main(["diagram", "--walk", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "apt-get install graphviz" in captured.err and "brew install graphviz" in captured.err
    assert not out.exists()
    dot = (tmp_path / "diagram.dot").read_text()
    assert dot.lstrip().startswith("digraph") and "gait_controller" in dot
    assert "diagram.dot instead" in captured.out


def test_bench_walk_json(capsys):
    rc = main(["bench", "walk", "--duration", "0.5", "--cases", "flat", "--json"])
    assert rc == 0
    captured = capsys.readouterr()
    assert "[1/1] flat seed 0" in captured.err and "\r" not in captured.err  # progress lines
    result = json.loads(captured.out.strip().splitlines()[-1])
    (case,) = result["cases"]
    assert case["case"] == "flat" and case["real_time_factor"] > 0
