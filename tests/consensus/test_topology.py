import pytest
import torch

from csar_torchrl.consensus import Topology, TopologySchedule


@pytest.mark.parametrize("factory", ["complete", "ring", "star", "line"])
@pytest.mark.parametrize("m", [1, 2, 3, 5, 8])
def test_factories_valid(factory, m):
    topo = getattr(Topology, factory)(m)
    a, w, lap = topo.adjacency, topo.mixing_matrix, topo.laplacian
    assert a.shape == (m, m)
    assert torch.equal(a, a.T) and (a >= 0).all() and (a.diagonal() == 0).all()
    torch.testing.assert_close(lap, torch.diag(a.sum(1)) - a)
    torch.testing.assert_close(w, torch.eye(m, dtype=torch.float64) - lap)
    torch.testing.assert_close(w.sum(0), torch.ones(m, dtype=torch.float64))
    torch.testing.assert_close(w.sum(1), torch.ones(m, dtype=torch.float64))
    assert topo.is_connected
    assert topo.convergence_factor < 1


def test_metropolis_weights_and_rules():
    star = Topology.star(4, center=0)
    # degrees: centre 3, leaves 1 -> a = 1 / (1 + 3)
    assert torch.allclose(star.adjacency[0, 1:], torch.full((3,), 0.25, dtype=torch.float64))
    md = Topology.line(4, weights="max_degree")  # d_max = 2 -> 1/3 on every edge
    assert torch.allclose(md.adjacency[1, 2], torch.tensor(1 / 3, dtype=torch.float64))
    const = Topology.ring(5, weights="constant", epsilon=0.2)
    assert torch.allclose(const.degree, torch.full((5,), 0.4, dtype=torch.float64))
    assert Topology.complete(5).convergence_factor < 1e-12  # W = 11^T / M
    with pytest.raises(ValueError, match="needs epsilon"):
        Topology.ring(4, weights="constant")
    with pytest.raises(ValueError, match="unknown weight rule"):
        Topology.ring(4, weights="uniformish")


def test_from_edges():
    t = Topology.from_edges([(0, 1, 0.3), (1, 2, 0.2)])
    assert t.num_agents == 3 and t.neighbors(1) == [0, 2]
    assert t.adjacency[2, 1] == 0.2
    t2 = Topology.from_edges([(0, 1), (1, 2), (2, 3)], num_agents=4)
    assert t2 == Topology.line(4)
    with pytest.raises(ValueError, match="out of range"):
        Topology.from_edges([(0, 4)], num_agents=3)
    with pytest.raises(ValueError, match="self-loop"):
        Topology.from_edges([(1, 1)], num_agents=3)


def test_invalid_topologies_raise_clear_errors():
    with pytest.raises(ValueError, match="square") as e:
        Topology(torch.zeros(2, 3))
    assert "Fix" in str(e.value)
    with pytest.raises(ValueError, match="not symmetric") as e:
        Topology(torch.tensor([[0.0, 0.2], [0.1, 0.0]]))
    assert "Fix" in str(e.value)
    with pytest.raises(ValueError, match="negative weight") as e:
        Topology(torch.tensor([[0.0, -0.2], [-0.2, 0.0]]))
    assert "Fix" in str(e.value)
    with pytest.raises(ValueError, match="NaN") as e:
        Topology(torch.tensor([[0.0, float("nan")], [float("nan"), 0.0]]))
    assert "Fix" in str(e.value)
    with pytest.raises(ValueError, match="non-zero diagonal") as e:
        Topology(torch.tensor([[0.5, 0.2], [0.2, 0.0]]))
    assert "Fix" in str(e.value)
    disc = torch.zeros(4, 4)
    disc[0, 1] = disc[1, 0] = disc[2, 3] = disc[3, 2] = 0.3
    with pytest.raises(ValueError, match="disconnected") as e:
        Topology(disc)
    assert "[[0, 1], [2, 3]]" in str(e.value) and "Fix" in str(e.value)
    assert not Topology(disc, check_convergence=False).is_connected


def test_unstable_four_ring_names_factor_and_metropolis():
    with pytest.raises(ValueError) as e:
        Topology.ring(4, weights="constant", epsilon=0.5)
    msg = str(e.value)
    assert "unstable" in msg and "convergence factor" in msg and "1.0000" in msg
    assert "Metropolis" in msg
    # the same graph with Metropolis weights is fine
    assert Topology.ring(4).convergence_factor == pytest.approx(1 / 3)


def test_empty_and_remove_agents():
    e = Topology.empty(3)
    assert torch.equal(e.mixing_matrix, torch.eye(3, dtype=torch.float64))
    survivors = Topology.ring(5).remove_agents([2])
    assert survivors.num_agents == 4 and survivors.is_connected  # 0-1, 3-4, 4-0 -> a line


def test_schedule():
    c4, r4 = Topology.complete(4), Topology.ring(4)
    s = TopologySchedule({0: c4, 10: r4})
    assert s(0) == c4 and s(9) == c4 and s(10) == r4 and s(1000) == r4
    assert s.num_agents == 4
    m1 = Topology.from_edges([(0, 1), (2, 3)], check_convergence=False)
    m2 = Topology.from_edges([(1, 2), (3, 0)], check_convergence=False)
    cyc = TopologySchedule([m1, m2])
    assert cyc(0) == m1 and cyc(1) == m2 and cyc(2) == m1
    fn = TopologySchedule(lambda step: r4 if step % 2 else c4)
    assert fn(3) == r4
    with pytest.raises(ValueError, match="step 0"):
        TopologySchedule({5: c4})
    with pytest.raises(ValueError, match="different numbers of agents"):
        TopologySchedule([c4, Topology.ring(3)])
    with pytest.raises(ValueError, match="must return a Topology"):
        TopologySchedule(lambda step: "ring")(0)


@pytest.mark.parametrize("m,w", [(2, 0.25), (4, 0.25), (4, 0.5), (6, 0.25), (6, 0.1)])
def test_star_center_self_weight_fixes_the_centre_and_still_reaches_the_average(m, w):
    c = m - 1
    topo = Topology.star(m, center=c, center_self_weight=w)
    mix = topo.mixing_matrix
    assert mix[c, c].item() == pytest.approx(w)
    edge = (1 - w) / (m - 1)
    for k in range(m - 1):
        assert mix[k, c].item() == pytest.approx(edge)
        assert mix[k, k].item() == pytest.approx(1 - edge)
    # doubly stochastic, symmetric: repeated mixing converges to the plain average
    assert torch.allclose(mix.sum(0), torch.ones(m, dtype=mix.dtype))
    assert torch.allclose(mix, mix.T)
    x = torch.arange(m, dtype=mix.dtype)
    assert torch.allclose(torch.linalg.matrix_power(mix, 400) @ x, x.mean().expand(m))
    assert topo.convergence_factor < 1


def test_star_center_self_weight_default_is_metropolis_and_bad_values_raise():
    # Metropolis' own weight of the centre is 1/M: passing it gives the same matrix
    assert torch.allclose(Topology.star(4, center=3).mixing_matrix,
                          Topology.star(4, center=3, center_self_weight=0.25).mixing_matrix)
    for bad in (0.0, 1.0, -0.1, 1.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="center_self_weight must lie in"):
            Topology.star(4, center=3, center_self_weight=bad)
    with pytest.raises(ValueError, match="m >= 2"):
        Topology.star(1, center=0, center_self_weight=0.5)
