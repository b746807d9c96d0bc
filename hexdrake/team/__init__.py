"""Multi-robot exploration (issue 14), the pure layer (no pydrake): the team's parameters and
robots, the simulated radio link (bandwidth cap, latency, loss, range and line of sight through
the terrain), the merge of a teammate's map updates into a robot's own map, the masking of
teammates out of a robot's clouds, and the coordination of goals (claims, yielding)."""
