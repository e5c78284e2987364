"""Complete edge sets (prediction.layers.SparseEdges.complete): a row for every cell of the
mask, used without autograd where most cells are edges. The forecast must be that of the sparse
edges, whatever the mask excludes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from prediction import HPNet, HPNetConfig, layers
from prediction.layers import SparseEdges, complete_edges
from prediction.synthetic import random_batch


def test_complete_dense_terms_equal_the_sparse_ones_at_the_edges() -> None:
    """Rows at every cell, viewed: at the mask's cells they equal the scattered sparse rows,
    node terms added alike."""
    generator = torch.Generator().manual_seed(0)
    mask = torch.rand(2, 1, 5, 7, generator=generator) < 0.6
    every = torch.randn(mask.numel(), 2, 4, 3, generator=generator)  # [cells, G, H, d]
    sparse_rows = every[mask.flatten()]  # the rows of the mask's cells, row-major
    node = torch.randn(2, 1, 1, 4, 7, 3, generator=generator)  # [B, 1, 1, H, S, d] layout
    complete = SparseEdges.complete(mask, torch.zeros(mask.numel(), 1))
    sparse = SparseEdges(mask, torch.zeros(int(mask.sum()), 1))
    full = complete.dense(every.transpose(0, 1), [None, node])
    scattered = sparse.dense(sparse_rows.transpose(0, 1), [None, node])
    for one, other in zip(full, scattered, strict=True):
        assert one.shape == other.shape == (*mask.shape, 4, 3)
        assert torch.equal(one[mask], other[mask])
    # where the mask excludes a cell, the complete term holds that cell's own row
    assert torch.equal(full[0][~mask], every[~mask.flatten()][:, 0])
    with pytest.raises(ValueError, match="complete edges"):
        complete.cells(4)


def test_complete_edges_only_without_autograd_and_when_mostly_full() -> None:
    mask = torch.ones(1, 1, 4, 4, dtype=torch.bool)
    with torch.no_grad():
        assert complete_edges(mask)
        assert not complete_edges(torch.zeros(1, 1, 4, 4, dtype=torch.bool))
        assert not complete_edges(torch.zeros(1, 0, 4, 4, dtype=torch.bool))
        half = mask.clone()
        half[..., :2] = False
        assert complete_edges(half)  # 8 of 16 cells: at the threshold
        half[0, 0, 0, 2] = False
        assert not complete_edges(half)
    assert not complete_edges(mask)  # autograd on: the training path stays sparse


@pytest.mark.parametrize("radius", [80.0, 12.0])
def test_forecast_with_complete_edges_equals_sparse(
    tiny_config: HPNetConfig, radius: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The whole no-grad forward with every edge set complete (even the sparse ones of small
    radii) against every edge set sparse, on scenes with agent padding and agents that come and
    go: the same forecasts to float rounding."""
    config = dataclasses.replace(tiny_config, spatial_radius=radius, agent_radius=radius)
    torch.manual_seed(0)
    model = HPNet(config).eval()
    batch = random_batch(np.random.default_rng(3), 2, (5, 9), 20, partial_fraction=0.5)
    built: list[bool] = []
    complete = SparseEdges.complete

    def spy(mask: torch.Tensor, values: torch.Tensor) -> SparseEdges:
        built.append(not bool(mask.all()))
        return complete(mask, values)

    monkeypatch.setattr(SparseEdges, "complete", staticmethod(spy))
    outputs = {}
    for fraction in (0.0, 2.0):  # every edge set complete; none
        monkeypatch.setattr(layers, "COMPLETE_FRACTION", fraction)
        with torch.no_grad():
            outputs[fraction] = model(batch)
    assert len(built) == 3 and any(built)  # spatial, temporal (shared by history), agent
    valid = outputs[0.0]["valid"]
    for key in ("proposal", "trajectory"):
        one, other = outputs[0.0][key], outputs[2.0][key]
        mask = valid[:, :, None].expand(one.shape[:4])
        assert (one[mask] - other[mask]).abs().max().item() < 1e-4
    assert (outputs[0.0]["logits"] - outputs[2.0]["logits"]).abs().max().item() < 1e-4
