"""The LLIF chip emulator against hand-computed traces of eq. 4.1, its limits, energy model and NIR."""

import numpy as np
import pytest
import scipy.sparse as sp

from dlrobo.errors import BadInputError
from dlrobo.spiking import SpikingNetwork
from dlrobo_neurochip.backend import NeurochipBackend
from dlrobo_neurochip.emulator import ChipSpec, rates_to_phase_steps, run_network
from dlrobo_neurochip.nir_io import read_nir, write_nir


def net(weights, threshold, leak, n_axons, floor=0):
    return SpikingNetwork(
        n_axons=n_axons,
        threshold=np.array(threshold),
        leak=np.array(leak),
        weights=sp.csc_matrix(np.array(weights)),
        floor=None if floor is None else np.full(len(threshold), floor),
    )


def test_integrate_threshold_reset_trace():
    # One always-on axon, weight 3, leak 1, threshold 10: Z = 2, 4, 6, 8, then 10 >= 10 fires and resets.
    run = run_network(net([[3, 0]], [10], [1], 1), np.array([1.0]), 12, record=np.array([0]))
    assert run.potentials.ravel().tolist() == [2, 4, 6, 8, 0, 2, 4, 6, 8, 0, 2, 4]
    assert run.spikes.ravel().astype(int).tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0]
    assert run.spike_counts.tolist() == [2] and run.neuron_spikes == 2 and run.axon_spikes == 12


def test_leak_with_and_without_a_floor():
    silent = np.array([0.0])
    floored = run_network(net([[5, 0]], [10], [2], 1, floor=0), silent, 3, record=np.array([0]))
    assert floored.potentials.ravel().tolist() == [0, 0, 0]
    unbounded = run_network(net([[5, 0]], [10], [2], 1, floor=None), silent, 3, record=np.array([0]))
    assert unbounded.potentials.ravel().tolist() == [-2, -4, -6]  # eq. 4.1 as written: no lower bound


def test_negative_leak_is_a_constant_drive():
    run = run_network(net([[0]], [4], [-1], 0), np.zeros(0), 9, record=np.array([0]))
    assert run.potentials.ravel().tolist() == [1, 2, 3, 0, 1, 2, 3, 0, 1]
    assert run.spike_counts.tolist() == [2]


def test_a_spike_reaches_its_target_on_the_next_tick():
    # Axon drives neuron 0 over threshold at once; neuron 0 -> neuron 1 with weight 7 (threshold 100).
    weights = [[20, 0, 0], [0, 7, 0]]
    run = run_network(net(weights, [10, 100], [0, 0], 1), np.array([1.0]), 4, record=np.array([0, 1]))
    assert run.spikes[:, 0].astype(int).tolist() == [1, 1, 1, 1]
    assert run.potentials[:, 1].tolist() == [0, 7, 14, 21]
    assert run.synaptic_events == 4 + 3  # four axon deliveries, three from neuron 0 (its 4th spike is unread)


def test_rate_coding_is_exact_and_even():
    assert rates_to_phase_steps(np.array([0.0, 0.25, 1.0, 2.0, -1.0])).tolist() == [0, 64, 256, 256, 0]
    # A neuron with threshold 1 relays its axon: an axon at rate 1/4 makes exactly 64 spikes in 256 ticks.
    run = run_network(net([[1, 0]], [1], [0], 1), np.array([0.25]), 256, record=np.array([0]))
    assert run.spike_counts.tolist() == [64] and run.axon_spikes == 64
    gaps = np.diff(np.flatnonzero(run.spikes[:, 0]))
    assert set(gaps.tolist()) == {4}


def test_rate_follows_eq_4_2_ramp():
    # Constant input x per tick, threshold alpha: rate = clip(x / alpha, 0, 1) (eq. 4.2).
    for drive, expected in [(-3, 0.0), (0, 0.0), (5, 0.25), (10, 0.5), (20, 1.0), (40, 1.0)]:
        run = run_network(net([[0]], [20], [-drive], 0), np.zeros(0), 400)
        assert run.rates[0] == pytest.approx(expected, abs=0.01)


def test_cardinality_is_enforced_per_neuron():
    five_values = [[1, 2, 3, 4, 5, 0]]
    with pytest.raises(BadInputError, match="neuron 0 receives 5 distinct.*allows 4"):
        run_network(net(five_values, [10], [0], 5), np.zeros(5), 1)
    repeated = [[2, 2, 2, 3, 3, 0]]  # many synapses, two distinct values: fine
    run_network(net(repeated, [10], [0], 5), np.zeros(5), 1)
    run_network(net(five_values, [10], [0], 5), np.zeros(5), 1, spec=ChipSpec(cardinality=5))


def test_a_network_loaded_once_runs_with_new_rates_and_is_checked_per_chip():
    loaded = net([[1, 2, 3, 4, 5, 0]], [10], [0], 5)
    first = run_network(loaded, np.full(5, 0.5), 40, spec=ChipSpec(cardinality=5))
    again = run_network(loaded, np.full(5, 0.25), 40, spec=ChipSpec(cardinality=5))
    assert again.spike_counts[0] < first.spike_counts[0]  # the new rates are used, not the first run's
    assert again.spike_counts.tolist() == run_network(net([[1, 2, 3, 4, 5, 0]], [10], [0], 5), np.full(5, 0.25), 40,
                                                      spec=ChipSpec(cardinality=5)).spike_counts.tolist()  # fmt: skip
    with pytest.raises(BadInputError, match="allows 4"):  # the same network on a smaller chip: checked again
        run_network(loaded, np.full(5, 0.5), 40)


def test_weight_range_and_integers_are_enforced():
    with pytest.raises(BadInputError, match="allows"):
        run_network(net([[300, 0]], [10], [0], 1), np.zeros(1), 1)
    with pytest.raises(BadInputError, match="integers"):
        net([[1.5, 0]], [10], [0], 1)
    with pytest.raises(BadInputError, match="positive"):
        net([[1, 0]], [0], [0], 1)
    with pytest.raises(BadInputError, match="axon rates"):
        run_network(net([[1, 0]], [10], [0], 1), np.zeros(2), 1)


def test_the_accumulator_limit_is_enforced():
    wide = ChipSpec(weight_min=-(1 << 30), weight_max=1 << 30)
    with pytest.raises(BadInputError, match="neuron 0 has 2 synapses.*32-bit"):
        run_network(net([[1 << 30, 1 << 30, 0]], [10], [0], 2), np.zeros(2), 1, spec=wide)
    with pytest.raises(BadInputError, match="32-bit range"):
        run_network(net([[1, 0]], [10], [0], 1), np.zeros(1), 1, initial_potential=np.array([1 << 31]))


def _reference_run(weights, threshold, leak, floor, n_axons, q, ticks):
    """Eq. 4.1 tick by tick in plain Python integers (dense weights, every source scanned)."""
    n = len(threshold)
    z, spiked, phase = [0] * n, [False] * n, [0] * n_axons
    counts, events, trace, axon_spikes = [0] * n, 0, [], 0
    for _ in range(ticks):
        sources = []
        for a in range(n_axons):
            phase[a] += q[a]
            if phase[a] >= 256:
                phase[a] -= 256
                sources.append(a)
        axon_spikes += len(sources)
        sources += [n_axons + j for j in range(n) if spiked[j]]
        acc = [0] * n
        for src in sources:
            for i in range(n):
                if weights[i][src]:
                    acc[i] += weights[i][src]
                    events += 1
        for i in range(n):
            v = z[i] + acc[i] - leak[i]
            spiked[i] = v >= threshold[i]
            z[i] = 0 if spiked[i] else max(v, floor[i])
            counts[i] += spiked[i]
        trace.append(list(z))
    return counts, events, trace, axon_spikes


@pytest.mark.parametrize("layout", ["scattered", "dense"])
@pytest.mark.parametrize("kernel", ["float32", "int32"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_networks_match_a_plain_reference_of_eq_4_1(seed, kernel, layout, monkeypatch):
    from dlrobo_neurochip import emulator

    if kernel == "int32":  # the path of networks whose potentials can leave float32's exact integers
        monkeypatch.setattr(emulator, "EXACT_FLOAT32", 0)
    # axons with no, one (the branch-free path, several sharing a target) and several targets, excitatory
    # and inhibitory; excitatory and inhibitory recurrence. "dense": most neurons get three one-target
    # axons (as the obstacle pipeline's psi units do), which the chip lays out as ranks by targets
    rng = np.random.default_rng(seed)
    n, n_axons, ticks = 12, 24 if layout == "scattered" else 60, 60
    weights = np.zeros((n, n_axons + n), np.int64)
    for a in range(n_axons):
        if a >= 24:
            targets = np.array([a % n]) if a % n != 5 and a != 59 else np.zeros(0, int)  # one column padded
        else:
            targets = rng.choice(n, size=a % 4, replace=False) if layout == "scattered" else np.zeros(0, int)
        weights[targets, a] = rng.integers(-20, 40, targets.size)
    recurrent = rng.random((n, n)) < 0.3
    weights[:, n_axons:][recurrent] = rng.integers(-30, 30, recurrent.sum())
    weights[:, n_axons:] = np.where(np.eye(n, dtype=bool), 0, weights[:, n_axons:])
    threshold = rng.integers(20, 60, n)
    leak = rng.integers(-3, 4, n)
    floor = np.where(rng.random(n) < 0.5, 0, -50)
    rates = rng.random(n_axons)
    network = SpikingNetwork(n_axons, threshold, leak, sp.csc_matrix(weights), floor=floor)
    spec = ChipSpec(cardinality=n + n_axons)
    chosen = emulator._exact_type(network, spec.reach(network), np.zeros(n, np.int64), floor.astype(np.int64), ticks)
    assert chosen.__name__ == kernel
    run = run_network(network, rates, ticks, record=np.arange(n), spec=spec)
    assert (emulator._programme(network, spec).grid[0] > 1) == (layout == "dense")
    q = rates_to_phase_steps(rates).tolist()
    counts, events, trace, axon_spikes = _reference_run(weights.tolist(), threshold.tolist(), leak.tolist(),
                                                        floor.tolist(), n_axons, q, ticks)  # fmt: skip
    assert run.spike_counts.tolist() == counts and run.synaptic_events == events
    assert run.axon_spikes == axon_spikes
    assert run.potentials.tolist() == trace


def test_energy_counts_every_spike_at_the_chip_cost():
    run = run_network(net([[3, 0]], [10], [1], 1), np.array([1.0]), 12)
    assert run.energy_j == pytest.approx((2 + 12) * 45e-12)
    cheap = run_network(net([[3, 0]], [10], [1], 1), np.array([1.0]), 12, spec=ChipSpec(pj_per_spike=1.0))
    assert cheap.energy_j == pytest.approx(14e-12)
    assert run.power_w(30.0) == pytest.approx(run.energy_j * 30.0)


def test_runs_a_hundred_thousand_neurons():
    n = 100_000
    big = SpikingNetwork(
        n_axons=0,
        threshold=np.full(n, 8),
        leak=np.full(n, -1),
        weights=sp.csc_matrix((n, n), dtype=np.int32),
        floor=np.zeros(n),
    )
    run = run_network(big, np.zeros(0), 16)
    assert run.neuron_spikes == 2 * n


def test_backend_runs_networks_and_applies_its_options():
    network = net([[1, 2, 3, 4, 5, 0]], [10], [0], 5)
    with NeurochipBackend(cardinality=5) as chip:
        assert chip.run_spiking(network, np.ones(5), 3).neuron_spikes == 3
    with NeurochipBackend() as chip, pytest.raises(BadInputError, match="allows 4"):
        chip.run_spiking(network, np.ones(5), 3)


def test_nir_round_trip(tmp_path):
    original = SpikingNetwork(
        n_axons=2,
        threshold=np.array([10, 7, 9]),
        leak=np.array([1, -2, 0]),
        weights=sp.csc_matrix(np.array([[3, 0, 0, 2, 0], [0, 1, 5, 0, -4], [2, 2, 0, 0, 0]])),
        floor=np.array([0, -5, 0]),
        names={"psi": slice(0, 1), "mu": slice(1, 3)},
    )
    back = read_nir(write_nir(original, tmp_path / "net.nir"))
    assert back.n_axons == 2 and (back.weights != original.weights).nnz == 0
    assert back.threshold.tolist() == [10, 7, 9] and back.leak.tolist() == [1, -2, 0]
    assert back.floor.tolist() == [0, -5, 0] and back.names == original.names
    rates = np.array([0.5, 1.0])
    a, b = run_network(original, rates, 50), run_network(back, rates, 50)
    assert a.spike_counts.tolist() == b.spike_counts.tolist()


def test_corrupt_nir_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.nir"
    bad.write_bytes(b"not hdf5 at all")
    with pytest.raises(BadInputError, match="not a readable NIR"):
        read_nir(bad)
    with pytest.raises(BadInputError, match="not found"):
        read_nir(tmp_path / "missing.nir")


def test_the_chip_counts_distinct_weights_as_the_network_does():
    rng = np.random.default_rng(5)
    for _trial in range(10):
        n, n_axons = 40, 30
        dense = np.where(rng.random((n, n_axons + n)) < 0.2, rng.integers(-256, 256, (n, n_axons + n)), 0)
        network = SpikingNetwork(n_axons, np.full(n, 10), np.zeros(n), sp.csc_matrix(dense))
        assert ChipSpec().distinct_weights(network).tolist() == network.distinct_weights_per_neuron().tolist()


def test_independent_halves_run_side_by_side_with_the_same_spikes(monkeypatch):
    from dlrobo_neurochip import emulator

    rng = np.random.default_rng(7)
    n, n_axons, ticks = 16, 30, 50  # two blocks of 8 neurons; axons 0-13 feed the first, 14-27 the second
    weights = np.zeros((n, n_axons + n), np.int64)
    for a in range(28):
        block = 0 if a < 14 else 8
        targets = block + rng.choice(8, size=1 + a % 3, replace=False)
        weights[targets, a] = rng.integers(-20, 40, targets.size)
    for block in (0, 8):  # recurrence within each block only; axons 28 and 29 reach no one
        inner = rng.random((8, 8)) < 0.4
        weights[block : block + 8, n_axons + block : n_axons + block + 8][inner] = rng.integers(-30, 30, inner.sum())
    weights[:, n_axons:] = np.where(np.eye(n, dtype=bool), 0, weights[:, n_axons:])
    threshold, leak, floor = rng.integers(20, 60, n), rng.integers(-3, 4, n), np.where(rng.random(n) < 0.5, 0, -50)
    rates = rng.random(n_axons)
    spec = ChipSpec(cardinality=n + n_axons)

    def fresh():
        return SpikingNetwork(n_axons, threshold, leak, sp.csc_matrix(weights), floor=floor)

    whole = run_network(fresh(), rates, ticks, spec=spec, count_from=10)
    monkeypatch.setattr(emulator, "PARALLEL_MIN_NEURONS", 0)
    split = fresh()
    run = run_network(split, rates, ticks, spec=spec, count_from=10)
    halves = sorted(part[0].tolist() for part in emulator._programme(split, spec).split[0])
    assert halves == [list(range(8)), list(range(8, 16))]
    one_thread = run_network(split, rates, ticks, spec=spec, count_from=10, threads=1)  # the same network, whole
    assert one_thread.spike_counts.tolist() == whole.spike_counts.tolist()
    assert run.spike_counts.tolist() == whole.spike_counts.tolist()
    assert (run.neuron_spikes, run.axon_spikes, run.synaptic_events) == (
        whole.neuron_spikes, whole.axon_spikes, whole.synaptic_events)  # fmt: skip
    counts, events, _, axon_spikes = _reference_run(weights.tolist(), threshold.tolist(), leak.tolist(),
                                                    floor.tolist(), n_axons, rates_to_phase_steps(rates).tolist(),
                                                    ticks)  # fmt: skip
    assert run.axon_spikes == axon_spikes and run.synaptic_events == events
