"""The exploration bounds applied to the metrics' truth, as the map applies them
(hexdrake.mapping.bounds): cells outside are untraversable, so the truly reachable area stops a
robot radius inside the bounds, as the robot's does."""

import dataclasses

import numpy as np

from hexdrake.mapping.bounds import inside


def bounded_truth(truth, polygon):
    """The TruthGrid with one ring of untraversable cells around it (the world's edge, which
    the map sees as outside the terrain's extent) and its cells outside `polygon` untraversable."""
    res = truth.resolution
    heights = np.pad(truth.heights, 1, mode="edge")
    trav = np.pad(truth.traversable, 1, constant_values=False)
    origin = np.asarray(truth.origin, dtype=float) - res
    xs = origin[0] + (np.arange(heights.shape[0]) + 0.5) * res
    ys = origin[1] + (np.arange(heights.shape[1]) + 0.5) * res
    ins = inside(polygon, xs[:, None], ys[None, :])
    trav &= ins
    steps = ~np.pad(truth.traversable, 1, constant_values=False)
    if truth.steps is not None:  # outside counts as a step: the robot radius keeps off it
        steps = np.pad(truth.steps, 1, constant_values=True)
    steps |= ~ins
    return dataclasses.replace(truth, heights=heights, traversable=trav, origin=origin, steps=steps)
