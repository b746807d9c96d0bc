"""Pictures of Drake diagrams: `Diagram.GetGraphvizString` rendered by pydot / Graphviz `dot`."""

import re
from pathlib import Path

from hexdrake.atomic import write_bytes, write_text

INSTALL_GRAPHVIZ = (
    "install Graphviz (Debian/Ubuntu: sudo apt-get install graphviz; Fedora: sudo dnf install "
    "graphviz; macOS: brew install graphviz; conda: conda install graphviz) or write the "
    "Graphviz source with a .dot file name"
)


STAGE_COLOURS = ("#e8f0fe", "#e6f4ea", "#fef7e0", "#fce8e6", "#f3e8fd", "#e0f7fa")


def group_systems(dot: str, groups: dict[str, list[str]]) -> str:
    """Draws each group of systems (by system name) inside a labelled, shaded cluster of
    Drake's Graphviz text, so the stages read as blocks; systems not named stay as they are."""
    lines = dot.split("\n")
    blocks, k = {}, 0  # system name -> (first line, last line) of its node
    while k < len(lines):
        if re.match(r"s\d+ \[shape=none", lines[k]):
            end = k
            while end < len(lines) and lines[end] != ">];":
                end += 1
            text = "\n".join(lines[k : end + 1])
            name = re.search(r"^name=([^<\s]+)", text, re.M)
            if name:
                blocks[name.group(1)] = (k, end)
            k = end
        k += 1
    moved, clusters = set(), []
    for n, (stage, names) in enumerate(groups.items()):
        spans = [blocks[x] for x in names if x in blocks and x not in moved]
        if not spans:
            continue
        moved.update(x for x in names if x in blocks)
        body = "\n".join("\n".join(lines[a : b + 1]) for a, b in spans)
        clusters.append(
            f"subgraph cluster_stage_{n} {{\nlabel=<<B>{stage}</B>>;\nstyle=filled;\n"
            f'color="{STAGE_COLOURS[n % len(STAGE_COLOURS)]}";\n{body}\n}}'
        )
    if not clusters:
        return dot
    drop = set()
    for x in moved:
        a, b = blocks[x]
        drop.update(range(a, b + 1))
    first = min(blocks[x][0] for x in moved)
    out = []
    for i, line in enumerate(lines):
        if i == first:
            out.extend(clusters)
        if i not in drop:
            out.append(line)
    return "\n".join(out)


def stage_groups(exp) -> dict[str, list[str]]:
    """{stage: [system names]} of an ExplorationDiagram's stages (thesis Table 4's modules), for
    write_diagram's groups."""
    return {stage: [x.get_name() for x in systems] for stage, systems in exp.stages.items()}


def write_diagram(diagram, path, max_depth: int = 1, groups=None) -> Path:
    """Writes the diagram as .svg, .png or .dot (by the file's suffix), atomically, with the
    systems of each `groups` entry ({label: [system names]}, e.g. the exploration stages) drawn
    in a labelled cluster. Raises RuntimeError naming the problem when Graphviz's `dot` is not
    installed (a .dot file needs no Graphviz)."""
    path = Path(path)
    dot = diagram.GetGraphvizString(max_depth=max_depth)
    if groups:
        dot = group_systems(dot, groups)
    if path.suffix == ".dot":
        return write_text(path, dot)
    import pydot

    (graph,) = pydot.graph_from_dot_data(dot)
    fmt = "png" if path.suffix == ".png" else "svg"
    try:
        data = graph.create(format=fmt)
    except (FileNotFoundError, OSError) as e:
        raise RuntimeError(
            f"Graphviz 'dot' is needed to draw {path.name} ({e}): {INSTALL_GRAPHVIZ}"
        ) from None
    return write_bytes(path, data)
