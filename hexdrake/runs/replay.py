"""The Meshcat replay of an exploration run (replay.html): the camera framed on the terrain before
the run, and after it the recording with the final map, waypoints and paths as one self-contained
page. Shared by `hexdrake explore` and the batch runner's workers (hexdrake.runs.batch).
"""

import sys

import numpy as np


def frame_terrain(meshcat, extent) -> None:
    """Points the Meshcat camera at the terrain from above and behind its -y side."""
    xmin, ymin, xmax, ymax = extent
    c = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, 0.0])
    span = max(xmax - xmin, ymax - ymin)
    meshcat.SetCameraPose(c + np.array([0.0, -0.75 * span, 0.9 * span]), c)


def start_replay(run, *, with_map_history: bool = True) -> None:
    """Frames the terrain and starts recording the robot (and the map's keyframes)."""
    exp = run.exp
    frame_terrain(exp.meshcat, exp.station.terrain.extent)
    exp.robot_visualizer.StartRecording()
    if with_map_history:  # the replay shows the map growing (MapVisualizer keyframes)
        exp.visualizer.start_history()


def replay_html(run, status: str) -> str | None:
    """The recording as one HTML page, with the final map drawn; after a run that ended in an
    error a scene that cannot be drawn gives None (with a note on stderr)."""
    from hexdrake.systems.map_visualizer import with_path_legend

    exp = run.exp
    try:
        if exp.visualizer.history is not None:
            exp.visualizer.finish_history(run.context.get_time())
        exp.robot_visualizer.StopRecording()
        exp.robot_visualizer.PublishRecording()
        # The final map, waypoints and paths as static objects in the replay.
        exp.visualizer.ForcedPublish(exp.visualizer.GetMyContextFromRoot(run.context))
        try:
            snapshot = run.live_map().snapshot()
        except ValueError:  # stopped before the map's first update: no map to draw
            snapshot = None
        if snapshot is not None:
            exp.visualizer.draw_map(snapshot)
        return with_path_legend(exp.meshcat.StaticHtml())
    except Exception as e:  # after a stage's error the scene may not draw: keep the rest
        if status != "error":
            raise
        print(f"note: no replay.html ({type(e).__name__}: {e})", file=sys.stderr)
        return None
