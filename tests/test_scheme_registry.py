"""The scheme registry (lmcsn_opt.scheme): capabilities given at registration and every list of scheme names
derived from them (fallback and base choices, the memory estimate, `lmcsn compare`), checked with a toy
scheme registered by the test itself."""

import dataclasses

import pytest

from lmcsn_opt import compare, config, memcheck, scheme
from lmcsn_opt.options import option


@dataclasses.dataclass(frozen=True)
class ToyOptions:
    solver: str = option("clarabel", "Solver.", choices=("clarabel", "scs"))


@pytest.fixture
def toy():
    """A toy heuristic (fallback, base) and a toy formulation with a solver option and a memory term."""

    @scheme.register("toy_heuristic", ToyOptions, fallback=True, base=True)
    class ToyHeuristic:
        def __init__(self, cfg, options):
            self.rr = scheme.make("round_robin", cfg)

        def decide(self, snap, state):
            return self.rr.decide(snap, state)

    @scheme.register("toy_formulation", ToyOptions, uses_cvxpy=True)
    class ToyFormulation(ToyHeuristic):
        @staticmethod
        def memory_terms(cfg, options, counts):
            return [("cells", 1000.0 * counts.n_cells, "toy rows")]

    yield ToyHeuristic, ToyFormulation
    scheme.unregister("toy_heuristic")
    scheme.unregister("toy_formulation")


def test_lists_follow_the_capabilities(toy):
    assert "toy_heuristic" in scheme.fallback_schemes() and "toy_heuristic" in scheme.base_schemes()
    assert "toy_formulation" not in scheme.fallback_schemes() + scheme.base_schemes()
    # the built-ins first (heuristics, then cvxpy schemes), then the others likewise
    names = scheme.scheme_names()
    assert names[:2] == ("greedy", "round_robin")
    assert names.index("bandwidth_pf") < names.index("toy_heuristic") < names.index("toy_formulation")
    # compare: by default the cvxpy schemes with a solver option, on that option's choices
    assert "toy_formulation" in compare.formulations() and "toy_heuristic" not in compare.formulations()
    assert compare.suitable_solvers("toy_formulation") == ("clarabel", "scs")
    assert compare.suitable_solvers("illumination_lp_pf") == ("clarabel", "scs")  # the objective's own list
    assert {"illumination_sca_pf", "power_maxmin", "bandwidth_pf"}.isdisjoint(compare.formulations())


def test_choices_derived_from_the_registry_are_checked(toy):
    s = config.parse_study('[scheme_options.illumination_lp]\nfallback = "toy_heuristic"\n'
                           '[scheme_options.power_maxmin]\nbase = "toy_heuristic"\n')
    cfg = s.scenario("default")
    assert cfg.scheme_options["illumination_lp"].fallback == "toy_heuristic"
    with pytest.raises(config.ConfigError) as e:
        config.parse_study('[scheme_options.illumination_lp]\nfallback = "toy_formulation"\n')
    assert e.value.key == "scheme_options.illumination_lp.fallback" and "'toy_heuristic'" in str(e.value)
    assert "'illumination_lp'" not in str(e.value)  # not a fallback: it can fail


def test_memory_estimate_counts_the_schemes_own_terms(toy):
    cfg = config.parse_study("").scenario("default")
    k = memcheck.counts(cfg, 2)
    heur = memcheck.chain_terms(cfg, k, ["toy_heuristic"], []).steps[0]
    form = memcheck.chain_terms(cfg, k, ["toy_formulation"], []).steps[0]
    labels = {t.what: t.bytes for t in form}
    assert labels["toy rows"] == 1000.0 * k.n_cells
    assert labels["cvxpy program"] == memcheck.B_CVXPY_CELL * k.n_cells
    assert {t.what for t in heur} == set(labels) - {"toy rows", "cvxpy program"}


def test_a_name_cannot_be_taken_twice(toy):
    with pytest.raises(ValueError, match="registered twice"):
        @scheme.register("toy_heuristic", ToyOptions)
        class Other:
            pass
    with pytest.raises(ValueError, match="identifier"):
        scheme.register("bad name", ToyOptions)
