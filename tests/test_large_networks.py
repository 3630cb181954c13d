"""Large networks: ``[network]`` lists from files and arrays, networks drawn as one study
sample, model.json with model.npz beside it, and ``[simulation] record``.

References: the inline scenario (the lists the files hold) for files and arrays, the
study's own draw (``jaxsync.study.sampling.draw_network``) for a drawn network, the
independent reader of tests/reference.py for model.npz, and the full trajectories for a
recorded subset.
"""

from __future__ import annotations

import json
import tomllib
import warnings
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from jaxsync import ScenarioError, load_scenario, scenario_from_dict
from jaxsync.cli import main
from jaxsync.study.sampling import SampleKey, draw_network, sample_seed

from reference import read_model

CASE2 = (resources.files("jaxsync") / "scenarios" / "paper_case2.toml").read_text()
#: the paper's target, design and agents: Case 2 without its network
HEAD = CASE2[:CASE2.index("[network]")]


def network_lists(N: int, seed: int = 1):
    """Ring plus two random in-edges per agent (no repeats), weights U[0.5, 1.5], delays
    U[0, 0.5], types uniform over a1..a3: the arrays a large scenario holds."""
    rng = np.random.default_rng(seed)
    types = np.array(["a1", "a2", "a3"])[rng.integers(0, 3, N)]
    i = np.concatenate([np.arange(N), np.repeat(np.arange(N), 2)])
    j = np.concatenate([(np.arange(N) - 1) % N, rng.integers(0, N, 2 * N)])
    keep = j != i
    codes = np.unique(j[keep] * N + i[keep], return_index=True)[1]
    j, i = j[keep][np.sort(codes)], i[keep][np.sort(codes)]
    a = rng.uniform(0.5, 1.5, len(j))
    delays = rng.uniform(0.0, 0.5, N)
    return types, j, i, a, delays


def scenario_text(network: str, simulation: str = "T = 0.5\ndt = 0.01\npoints = 11\n") -> str:
    return HEAD + "[network]\n" + network + "\n[simulation]\n" + simulation


def inline_network(types, j, i, a, delays) -> str:
    edges = ", ".join(f"[{int(x)}, {int(y)}, {float(w)!r}]" for x, y, w in zip(j, i, a))
    return (f"agents = {json.dumps(types.tolist())}\nedges = [{edges}]\n"
            f"delays = {json.dumps([float(d) for d in delays])}\n")


def write_files(folder: Path, types, j, i, a, delays, edges="edges.npz",
                delays_file="delays.npy") -> str:
    (folder / "types.csv").write_text("\n".join(types.tolist()) + "\n")
    if edges.endswith(".npz"):
        np.savez(folder / edges, j=j, i=i, a=a)
    else:
        (folder / edges).write_text("j,i,a\n" + "".join(
            f"{int(x)},{int(y)},{float(w)!r}\n" for x, y, w in zip(j, i, a)))
    if delays_file.endswith(".npy"):
        np.save(folder / delays_file, delays)
    else:
        (folder / delays_file).write_text("".join(f"{float(d)!r}\n" for d in delays))
    return (f'agents = "types.csv"\nedges = "{edges}"\ndelays = "{delays_file}"\n')


def simulate_files(capsys, scenario: Path, out: Path) -> dict:
    assert main(["simulate", str(scenario), "--out", str(out), "--no-plot", "--quiet"]) == 0
    capsys.readouterr()
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


# ----------------------------------------------------------------- files and inline lists

@pytest.mark.slow
def test_inline_and_file_networks_give_the_same_files_to_the_bit(tmp_path, capsys):
    """2,000 agents of the paper's types given inline, as .csv/.npz/.npy files and as
    .csv files throughout: result.json, trajectories.npz, model.json and model.npz are
    identical byte for byte; model.json holds each type once, and model.npz re-read by the
    independent reader gives every agent of the model (types, x0 of its own order)."""
    lists = network_lists(2000)
    inline = tmp_path / "inline.toml"
    inline.write_text(scenario_text(inline_network(*lists)))
    files = tmp_path / "files.toml"
    files.write_text(scenario_text(write_files(tmp_path, *lists)))
    text = tmp_path / "text"
    text.mkdir()
    (text / "s.toml").write_text(scenario_text(write_files(
        text, *lists, edges="edges.csv", delays_file="delays.csv")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = simulate_files(capsys, inline, tmp_path / "a")
        b = simulate_files(capsys, files, tmp_path / "b")
        c = simulate_files(capsys, text / "s.toml", tmp_path / "c")
    assert set(a) == {"result.json", "trajectories.npz", "model.json", "model.npz"}
    assert a == b == c
    head = json.loads(a["model.json"])
    assert set(head["types"]) == {"a1", "a2", "a3"} and head["arrays"] == "model.npz"
    assert len(a["model.json"]) < 20_000          # the types once, not 2,000 agents
    full = read_model(tmp_path / "a")
    types, j, i, w, delays = lists
    assert [x["type"] for x in full["agents"]] == types.tolist()
    # each agent's x0 has its own type's order, and the orders differ (padding is used)
    assert all(len(x["x0"]) == len(x["A"]) for x in full["agents"])
    assert len({len(x["A"]) for x in full["agents"]}) > 1
    np.testing.assert_array_equal(np.array(full["edges"]), np.column_stack([j, i, w]))
    np.testing.assert_array_equal(full["delays"], delays)
    r = json.loads(a["result.json"])
    assert r["N"] == 2000
    tr = np.load(tmp_path / "a" / "trajectories.npz")
    assert tr["y"].shape == (11, 2000, 1)


def test_arrays_and_a_networkx_graph_in_the_api_equal_the_lists():
    """scenario_from_dict takes NumPy arrays for agents, edges and delays, a networkx
    DiGraph as edges, NumPy integers as integers, and gives the lists' network."""
    nx = pytest.importorskip("networkx")
    types, j, i, a, delays = network_lists(60)
    base = tomllib.loads(scenario_text(inline_network(types, j, i, a, delays)))
    ref = scenario_from_dict(base).network
    d = dict(base, network={"agents": types, "edges": np.column_stack([j, i, a]),
                            "delays": delays})
    d["simulation"] = dict(base["simulation"], seed=np.int64(0), points=np.int64(11))
    net = scenario_from_dict(d).network
    assert net.agents == ref.agents
    np.testing.assert_array_equal(net.edges, ref.edges)
    np.testing.assert_array_equal(net.delays, ref.delays)
    g = nx.DiGraph()
    g.add_nodes_from(range(60))
    g.add_weighted_edges_from(zip(j.tolist(), i.tolist(), a.tolist()))
    net = scenario_from_dict(dict(d, network=dict(d["network"], edges=g))).network
    order = np.lexsort((net.edges[:, 1], net.edges[:, 0]))
    ref_order = np.lexsort((ref.edges[:, 1], ref.edges[:, 0]))
    np.testing.assert_array_equal(net.edges[order], ref.edges[ref_order])


def test_python_control_models_give_the_same_design():
    """A python-control StateSpace as the target and as an agent type gives the design
    (rho, eps, F, K) of the matrices they hold."""
    control = pytest.importorskip("control")
    from jaxsync import design
    base = tomllib.loads(CASE2)
    d = dict(base)
    d["target"] = control.ss(*(np.array(base["target"][k], float) for k in "ABC"), 0)
    d["agents"] = dict(base["agents"], a2=control.ss(
        *(np.array(base["agents"]["a2"][k], float) for k in "ABC"), 0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d1, d2 = design(scenario_from_dict(base)), design(scenario_from_dict(d))
    assert d1.protocol.rho == d2.protocol.rho and d1.protocol.eps == d2.protocol.eps
    np.testing.assert_array_equal(d1.protocol.K, d2.protocol.K)
    np.testing.assert_array_equal(d1.agents["a2"].A, d2.agents["a2"].A)


def test_a_byte_order_mark_is_not_part_of_the_toml(tmp_path):
    f = tmp_path / "bom.toml"
    f.write_bytes(b"\xef\xbb\xbf" + CASE2.encode())
    assert load_scenario(f).network.N == 5


def test_empty_edges_and_empty_graphs_are_refused_alike():
    """``edges = []`` and ``graphs = [[]]`` are both refused at load, in one line."""
    base = tomllib.loads(CASE2)
    for net, needle in (({"edges": []}, "edges is empty"),
                        ({"graphs": [[]], "switch_period": 1.0}, "graphs[0] is empty")):
        n = {k: v for k, v in base["network"].items() if k != "edges"} | net
        with pytest.raises(ScenarioError, match=needle.replace("[", r"\[")) as exc:
            scenario_from_dict(dict(base, network=n))
        assert "\n" not in str(exc.value)


# ----------------------------------------------------------------- refusals

BAD = [  # (file name, content, needles: the file, the row, the fix)
    ("edges.csv", "j,i,w\n0,1,1\n", ("edges.csv", "line 1", "header line j,i,a")),
    ("edges.csv", "j,i,a\n0,1,1\n1,2,1\n2,7,1\n", ("edges.csv", "line 4", "i = 7",
                                                  "use indices 0..3")),
    ("edges.csv", "j,i,a\n0,1,1\n1,2,nan\n", ("edges.csv", "line 3", "weight a = nan",
                                             "must be positive")),
    ("edges.csv", "j,i,a\n0,1,1\n1,1,1\n", ("edges.csv", "line 3", "self loop", "remove")),
    ("edges.csv", "j,i,a\n0,1,1\n0,1,2\n", ("edges.csv", "line 3", "repeats the edge 0 -> 1 "
                                           "of line 2", "give each edge once")),
    ("edges.npz", {"j": [0, 1], "i": [1, 2], "a": [1.0, np.nan]},
     ("edges.npz", "row 1", "weight a = nan")),
    ("edges.npz", {"j": [0, 1], "i": [1, 9]}, ("edges.npz", "row 1", "out of range")),
    ("edges.npz", {"j": [0, 1.5], "i": [1, 2]}, ("edges.npz", "row 1", "not an integer")),
    ("edges.npz", {"src": [0], "dst": [1]}, ("edges.npz", "holds dst, src", "arrays j and i")),
    ("edges.npy", np.zeros((3, 4)), ("edges.npy", "shape (3, 4)", "(E, 2) or (E, 3)")),
    ("delays.npy", np.zeros(3), ("delays.npy", "3 entries for N = 4", "one delay per")),
    ("delays.npy", np.array([0.1, -1, 0.2, 0.3]), ("delays.npy", "row 1", ">= 0")),
    ("delays.csv", "0.1\n0.2\nx\n0.3\n", ("delays.csv", "one value per line")),
    ("types.csv", "a1\na2\nb7\na1\n", ("types.csv", "line 3", "'b7'", "define [agents.b7]")),
]


def _put(folder: Path, name: str, content) -> None:
    if isinstance(content, str):
        (folder / name).write_text(content)
    elif isinstance(content, dict):
        np.savez(folder / name, **{k: np.array(v) for k, v in content.items()})
    else:
        np.save(folder / name, content)


@pytest.mark.parametrize("name, content, needles", BAD, ids=[f"{b[0]}-{k}"
                                                            for k, b in enumerate(BAD)])
def test_bad_network_files_are_refused_in_one_line_and_nothing_is_written(
        tmp_path, capsys, name, content, needles):
    good = {"agents": ("types.csv", "a1\na2\na3\na1\n"),
            "edges": ("edges.npz", {"j": [0, 1, 2, 3], "i": [1, 2, 3, 0]}),
            "delays": ("delays.npy", np.full(4, 0.1))}
    key = {"types": "agents", "edges": "edges", "delays": "delays"}[name.split(".")[0]]
    good[key] = (name, content)
    lines = []
    for k, (f, c) in good.items():
        _put(tmp_path, f, c)
        lines.append(f'{k} = "{f}"')
    scen = tmp_path / "s.toml"
    scen.write_text(scenario_text("\n".join(lines) + "\n"))
    out = tmp_path / "out"
    rc = main(["simulate", str(scen), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: s.toml: [network] "), err
    for n in needles:
        assert n in err[0], err[0]
    assert not out.exists()


@pytest.mark.parametrize("network, needles", [
    ('agents = "missing.csv"\nedges = "e.npz"\ndelays = "d.npy"',
     ("agents file missing.csv is not found", "beside the scenario")),
    ('agents = "types.xlsx"\nedges = "e.npz"\ndelays = "d.npy"',
     ("agents = 'types.xlsx'", ".csv, .txt, .npy")),
    ('family = "barabasi_albert"\nN = 50\nedges = "e.npz"',
     ("mixes a drawn network (family) with the listed key edges", "not both")),
    ('N = 50\nseed = 2', ("has N, seed but no family", "add family")),
    ('family = "barabasi_albrt"\nN = 50', ("barabasi_albrt", "barabasi_albert")),
    ('family = "ring"\nN = 50\nagent_types = ["a1", "a9"]', ("a9", "define [agents.a9]")),
])
def test_bad_network_keys_are_refused_in_one_line(tmp_path, capsys, network, needles):
    np.savez(tmp_path / "e.npz", j=[0], i=[1])
    np.save(tmp_path / "d.npy", np.zeros(2))
    scen = tmp_path / "s.toml"
    scen.write_text(scenario_text(network + "\n"))
    out = tmp_path / "out"
    rc = main(["simulate", str(scen), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    for n in needles:
        assert n in err[0], err[0]
    assert not out.exists()


def test_a_drawn_network_refuses_a_simulation_seed():
    d = tomllib.loads(scenario_text('family = "ring"\nN = 10\n', "T = 1.0\nseed = 4\n"))
    with pytest.raises(ScenarioError, match=r"\[simulation\] seed is given but the network "
                       r"is drawn.*remove \[simulation\] seed"):
        scenario_from_dict(d)


def test_record_is_refused_when_not_agents(tmp_path):
    for rec, needle in (("[0, 5]", r"record\[1\] = 5 is out of range for N = 5"),
                        ("[1, 1]", r"record\[1\] = 1 repeats an agent"),
                        ('"some"', "record = 'some' is not known"),
                        ("[0.5]", "is not a list of agent indices")):
        d = tomllib.loads(CASE2.replace("seed = 0", f"seed = 0\nrecord = {rec}"))
        with pytest.raises(ScenarioError, match=needle):
            scenario_from_dict(d)


# ----------------------------------------------------------------- drawn networks

def _study_twin(N: int, family: str, seed: int, samples: int, scale: float):
    """The study file with one family, size and scale that a drawn [network] names."""
    return scenario_from_dict(tomllib.loads(HEAD + f"""
[study]
families = ["{family}"]
sizes = [{N}]
samples = {samples}
delay_scale = [{scale}]
agent_types = ["a1", "a2", "a3"]
weights = [0.5, 1.5]
seed = {seed}
"""))


@pytest.mark.parametrize("family, N, sample", [("barabasi_albert", 100_000, 1),
                                               ("erdos_renyi", 300, 0), ("ring", 7, 4)])
def test_a_drawn_network_is_the_study_sample(family, N, sample):
    """family = ..., N, seed, sample, agent_types, weights, delay_scale draw exactly the
    network (types, edges, delays, initial-state seed) of that study's sample."""
    d = tomllib.loads(scenario_text(
        f'family = "{family}"\nN = {N}\nseed = 3\nsample = {sample}\n'
        f'agent_types = ["a1", "a2", "a3"]\nweights = [0.5, 1.5]\ndelay_scale = 0.8\n',
        "T = 1.0\n"))
    net = scenario_from_dict(d).network
    st = _study_twin(N, family, 3, sample + 1, 0.8)
    key = SampleKey(family, N, 0.8, sample)
    ref = draw_network(st, key, sample_seed(st.study, key))
    assert net.agents == tuple(ref.types) and net.x0_seed == ref.x0_seed
    np.testing.assert_array_equal(net.edges, ref.edges)
    np.testing.assert_array_equal(net.delays, ref.delays)
    assert net.N == N


def test_a_drawn_network_simulates_from_the_study_initial_states():
    """simulate() of a drawn network starts from the initial states the study's sample
    starts from (assemble with the drawn x0 seed), not from [simulation] seed."""
    from jaxsync import design, simulate
    from jaxsync.sim.network import initial_states
    d = tomllib.loads(scenario_text('family = "ring"\nN = 8\nseed = 5\n',
                                    "T = 0.2\ndt = 0.02\npoints = 3\n"))
    sc = scenario_from_dict(d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dz = design(sc)
        res = simulate(sc, design=dz)
    orders = [dz.agents[t].order for t in sc.network.agents]
    for x, ref in zip(res.model.x0, initial_states(orders, sc.network.x0_seed)):
        np.testing.assert_array_equal(x, ref)


# ----------------------------------------------------------------- record

@pytest.mark.slow
@pytest.mark.parametrize("kernel", ["jax", "c"])
def test_a_recorded_subset_is_those_agents_of_the_full_run(monkeypatch, kernel):
    """record = [i, ...] keeps exactly those agents' y (by the JAX step and by the
    compiled kernel), the sync error over all agents unchanged; "none" keeps no y; the
    default above 10,000 agents is "none"."""
    from jaxsync import design, simulate
    monkeypatch.setenv("JAXSYNC_KERNEL", kernel)
    from jaxsync.models.files import RECORD_ALL_UP_TO
    types, j, i, a, delays = network_lists(1500)
    base = tomllib.loads(scenario_text(inline_network(types, j, i, a, delays)))
    full = scenario_from_dict(base)
    pick = [1499, 3, 700]
    sub = scenario_from_dict(dict(base, simulation=dict(base["simulation"], record=pick)))
    none = scenario_from_dict(dict(base, simulation=dict(base["simulation"],
                                                         record="none")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dz = design(full)
        r_full, r_sub, r_none = (simulate(s, design=dz) for s in (full, sub, none))
    np.testing.assert_array_equal(r_sub.y, r_full.y[:, pick])
    assert r_sub.recorded == tuple(pick) and r_none.y is None
    for r in (r_sub, r_none):
        np.testing.assert_array_equal(r.sync_error, r_full.sync_error)
    big = tomllib.loads(scenario_text('family = "ring"\nN = 10001\n', "T = 1.0\n"))
    assert RECORD_ALL_UP_TO == 10_000
    assert scenario_from_dict(big).simulation.record == "none"
    big["network"]["N"] = 10_000
    assert scenario_from_dict(big).simulation.record == "all"


def test_the_memory_estimate_counts_the_recorded_agents():
    """A recorded subset costs its own outputs plus one chunk of every agent's (what the
    kernel writes before the subset is taken), far below recording all agents, and above
    recording none."""
    from jaxsync.sim.memory import estimate
    args = (1, 1_000_000, 5.0, 3, 1, 53, 3_000_000, 1001)
    every = estimate(*args, record_y=True)
    some = estimate(*args, record_y=True, recorded=100, chunk=8)
    none = estimate(*args, record_y=False)
    f = 8
    assert every.outputs - none.outputs == 2 * f * 1001 * 1_000_000
    assert some.outputs - none.outputs == 2 * f * 1001 * 100 + 2 * f * 8 * 1_000_000
    assert some.total - some.outputs == none.total - none.outputs


@pytest.mark.parametrize("kind", ["parquet", "npy", "npz-without-a", "csv-j-i"])
def test_every_edge_file_kind_reads_the_same_graph(tmp_path, kind):
    """.parquet (columns j, i, a), .npy (E, 3), .npz without a and .csv with the header
    j,i (weights 1) give the edge arrays of the inline lists."""
    types, j, i, a, delays = network_lists(40)
    if kind in ("npz-without-a", "csv-j-i"):
        a = np.ones(len(j))
    ref = scenario_from_dict(tomllib.loads(scenario_text(inline_network(types, j, i, a,
                                                                        delays)))).network
    if kind == "parquet":
        pa = pytest.importorskip("pyarrow")
        import pyarrow.parquet as pq
        pq.write_table(pa.table({"j": j, "i": i, "a": a}), tmp_path / "e.parquet")
        name = "e.parquet"
    elif kind == "npy":
        np.save(tmp_path / "e.npy", np.column_stack([j, i, a]))
        name = "e.npy"
    elif kind == "npz-without-a":
        np.savez(tmp_path / "e.npz", j=j, i=i)
        name = "e.npz"
    else:
        (tmp_path / "e.csv").write_text("j,i\n" + "".join(f"{x},{y}\n" for x, y in zip(j, i)))
        name = "e.csv"
    np.save(tmp_path / "d.npy", delays)
    np.save(tmp_path / "t.npy", types)
    f = tmp_path / "s.toml"
    f.write_text(scenario_text(f'agents = "t.npy"\nedges = "{name}"\ndelays = "d.npy"\n'))
    net = load_scenario(f).network
    assert net.agents == ref.agents
    np.testing.assert_array_equal(net.edges, ref.edges)
    np.testing.assert_array_equal(net.delays, ref.delays)


def test_a_drawn_network_beyond_the_simulator_is_refused_before_it_is_drawn():
    d = tomllib.loads(scenario_text('family = "ring"\nN = 3000000000\n', "T = 1.0\n"))
    with pytest.raises(ScenarioError, match=r"N = 3000000000 is more agents than the "
                       r"simulator indexes .*; draw fewer agents"):
        scenario_from_dict(d)
