import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, LeafSystem

from hexdrake.systems.stage_timing import stage_summary, timed


class Counter(LeafSystem):
    def __init__(self, period):
        super().__init__()
        self._x = self.DeclareDiscreteState(BasicVector([0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._x).get_value()
        discrete_state.get_mutable_vector(self._x).set_value(x + 1.0)


def test_timed_subclass_records_every_update_and_keeps_behaviour():
    system = timed(Counter)(0.1)
    assert isinstance(system, Counter)
    sim = Simulator(system)
    sim.AdvanceTo(1.0)
    n = sim.get_context().get_discrete_state(0).get_value()[0]
    assert n == 10  # t = 0, 0.1, ..., 0.9 (the event at t = 1.0 runs in the next step)
    assert len(system.stage_times_ms) == 10
    cpu = system.stage_times_ms.since(0, cpu=True)
    assert cpu.size == 10 and np.all(cpu >= 0) and np.all(np.isfinite(cpu))
    assert timed(Counter) is timed(Counter)


def test_stage_summary():
    s = stage_summary([1.0, 3.0], sim_time_s=2.0, wall_time_s=0.008)
    assert s["rate_hz"] == 1.0 and s["mean_ms"] == 2.0 and s["max_ms"] == 3.0
    assert np.isclose(s["wall_share"], 0.5)
    assert stage_summary([], 1.0, 1.0)["updates"] == 0


def test_stage_times_keep_all_figures_in_bounded_memory():
    """10 000 durations 0, 1, ..., 9999 ms: count, total, max of all; only the last 100 kept,
    and the summary equals that of the whole list."""
    import pytest

    from hexdrake.systems.stage_timing import StageTimes, total_ms

    st = StageTimes(recent=100)
    values = [float(k) for k in range(10_000)]
    for v in values:
        st.append(v)
    assert len(st) == 10_000 and st.total_ms == sum(values) and st.max_ms == 9999.0
    assert list(st) == values[-100:]
    assert list(st.since(9_950)) == values[9_950:]
    assert list(st.since(0)) == values[-100:]  # older ones are gone
    assert st.since(10_000).size == 0
    assert stage_summary(st, 100.0, 50.0) == pytest.approx(stage_summary(values, 100.0, 50.0))
    assert total_ms(st) == total_ms(values)


def test_stage_times_cpu_figures_mean_last_and_clear():
    """Wall k ms and CPU k / 2 ms for k = 1..10: means 5.5 / 2.75, maxima 10 / 5, last 10 / 5;
    an update without its CPU time makes the CPU figures nan (not a wrong mean); clear forgets."""
    import math

    from hexdrake.timing import StageTimes

    st = StageTimes(recent=4)
    for k in range(1, 11):
        st.append(float(k), k / 2.0)
    assert (st.mean_ms, st.mean_cpu_ms, st.max_ms, st.max_cpu_ms) == (5.5, 2.75, 10.0, 5.0)
    assert (st.last, st.last_cpu) == (10.0, 5.0)
    assert list(st.since(8, cpu=True)) == [4.5, 5.0]
    st.append(1.0)
    assert math.isnan(st.mean_cpu_ms) and math.isnan(st.max_cpu_ms) and st.max_ms == 10.0
    st.clear()
    assert len(st) == 0 and st.mean_ms == 0.0 and math.isnan(st.last) and st._recent.maxlen == 4


def test_frozen_heap_parks_the_objects_alive_at_the_start_and_gives_them_back():
    import gc

    from hexdrake.timing import frozen_heap

    class Cycle:
        pass

    def cycle():
        a, b = Cycle(), Cycle()
        a.other, b.other = b, a  # only the cyclic collector frees these

    assert gc.get_freeze_count() == 0
    with frozen_heap():
        parked = gc.get_freeze_count()
        assert parked > 1000  # the modules, this test's frames
        cycle()  # garbage made during the run is still collected
        assert gc.collect() >= 2
        assert gc.get_freeze_count() == parked
    assert gc.get_freeze_count() == 0  # back to the collector at the end
    with pytest.raises(RuntimeError), frozen_heap():
        raise RuntimeError("a run that fails")
    assert gc.get_freeze_count() == 0
