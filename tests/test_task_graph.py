import pytest

from tract_core.task_graph import WIPING_GRAPH, Phase, TaskGraph


def test_wiping_graph_legal_sets_match_eq4():
    g = WIPING_GRAPH
    assert g.legal(Phase.P0) == {0, 1}
    assert g.legal(Phase.P3) == {3, 4}  # the P3 self-loop is "stay"
    assert g.legal(Phase.P4) == {4, 5, 2}  # n(P4) = P5 plus the rework edge P4 -> P2
    assert g.legal(Phase.P5) == {5}
    assert g.successor(Phase.P4) == Phase.P5
    assert g.successor(Phase.P5) is None and g.is_terminal(Phase.P5)
    assert g.is_rework(4, 2) and not g.is_rework(3, 4)
    assert 3 in g.self_loops


def test_legal_sequences():
    g = WIPING_GRAPH
    assert g.is_legal_sequence([0, 0, 1, 2, 3, 3, 4, 2, 3, 4, 5, 5])
    assert not g.is_legal_sequence([0, 2])  # skips P1
    assert not g.is_legal_sequence([1, 2])  # does not start at P0
    assert not g.is_legal_sequence([0, 1, 2, 3, 2])  # P3 -> P2 is not registered


def test_branching_graph_can_be_declared_but_routing_refuses_it():
    g = TaskGraph(names=("a", "b", "c"), successors=((1, 2), (), ()), rework=((), (), ()))
    assert g.legal(0) == {0, 1, 2}
    with pytest.raises(NotImplementedError):
        g.successor(0)


def test_graph_validation_and_round_trip():
    with pytest.raises(ValueError):
        TaskGraph(names=("a",), successors=((3,),), rework=((),))
    assert TaskGraph.from_dict(WIPING_GRAPH.to_dict()) == WIPING_GRAPH
