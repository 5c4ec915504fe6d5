"""consensus_core.simulation.memory: a horizon is checked against memory before anything is allocated."""

from __future__ import annotations

import pytest

from consensus_core.config import parse_experiment
from consensus_core.design.network_design import design_network
from consensus_core.errors import ConfigError
from consensus_core.simulation.memory import check_trajectory_memory, trajectory_bytes

from models import paper_config  # noqa: E402 (tests/)


def test_bytes_count_every_column_and_a_huge_horizon_is_refused():
    d = design_network(parse_experiment(paper_config(simulation={"T": 1.0}), source="p.yaml"))
    # 101 rows; per row: t + 5 agents x (y 1 + xi_hat 3 + v 1 + segment 1 + used 1) + sum(n_x + q + u 1)
    per_row = 1 + 5 * (1 + d.r + 1 + 2) + sum(a.n_x + a.comp.order + 1 for a in d.agents)
    assert trajectory_bytes(d) == 8 * 101 * per_row
    assert check_trajectory_memory(d, available=10 * trajectory_bytes(d)) == trajectory_bytes(d)
    # --T 1e6 at h = 0.01: 10^8 rows of 60 numbers = 44.7 GiB: refused, naming the keys (nothing allocated)
    big = design_network(parse_experiment(paper_config(simulation={"T": 1e6}), source="p.yaml"))
    with pytest.raises(ConfigError, match=r"p.yaml: key 'simulation.T': .* would need 44.70 GiB for "
                                          r"100000001 samples .*shorten simulation.T or lengthen simulation.h"):
        check_trajectory_memory(big, what="the monitor", available=16 * 2**30)
