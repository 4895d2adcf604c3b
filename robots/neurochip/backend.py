"""The neuromorphic chip backend: runs LLIF networks on the emulator (thesis eq. 4.1).

Options: cardinality (distinct non-zero weights per neuron, 4 on the cited chip), pj_per_spike (45).
Run options beside `record` and `count_from`: `threads` (2: a network's independent halves side by side,
as a chip's cores run; 1: as one; the spikes are the same).
"""

from __future__ import annotations

from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from dlrobo.backend import Backend
from dlrobo.capabilities import SpikingCompute

if TYPE_CHECKING:
    from dlrobo.spiking import SpikingNetwork, SpikingRun


class NeurochipBackend(Backend, SpikingCompute):
    summary = "Emulated digital leaky integrate-and-fire neuromorphic chip (integer LLIF neurons, 45 pJ/spike)"
    kind = "compute"
    capabilities = frozenset({"spiking_compute"})
    limits = MappingProxyType({"weight_cardinality": 4, "pj_per_spike": 45.0, "tick_s": 1e-3})
    run_options = frozenset({"record", "count_from", "threads"})

    def __init__(self, cardinality: int | None = None, pj_per_spike: float | None = None, **options: Any) -> None:
        super().__init__(**options)
        from dlrobo_neurochip.emulator import ChipSpec  # noqa: PLC0415 - numba loads with the emulator

        self.spec = ChipSpec(
            cardinality=int(cardinality or self.limits["weight_cardinality"]),
            pj_per_spike=float(pj_per_spike or self.limits["pj_per_spike"]),
        )

    def check(self, network: SpikingNetwork) -> None:
        """Raise BadInputError if `network` breaks the chip's limits (usable before connecting)."""
        self.spec.check(network)

    def _run_spiking(self, network: SpikingNetwork, axon_rates: Any, ticks: int, **options: Any) -> SpikingRun:
        from dlrobo_neurochip.emulator import run_network  # noqa: PLC0415

        return run_network(network, axon_rates, ticks, spec=self.spec, **options)
