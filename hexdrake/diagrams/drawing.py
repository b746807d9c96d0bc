"""Pictures of Drake diagrams: `Diagram.GetGraphvizString` rendered by pydot / Graphviz `dot`."""

from pathlib import Path

from hexdrake.atomic import write_bytes, write_text

INSTALL_GRAPHVIZ = (
    "install Graphviz (Debian/Ubuntu: sudo apt-get install graphviz; Fedora: sudo dnf install "
    "graphviz; macOS: brew install graphviz; conda: conda install graphviz) or write the "
    "Graphviz source with a .dot file name"
)


def write_diagram(diagram, path, max_depth: int = 1) -> Path:
    """Writes the diagram as .svg, .png or .dot (by the file's suffix), atomically. Raises
    RuntimeError naming the problem when Graphviz's `dot` is not installed (a .dot file needs
    no Graphviz)."""
    path = Path(path)
    dot = diagram.GetGraphvizString(max_depth=max_depth)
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
