"""The paper's models (section 4), written out independently of the shipped TOML files."""

import numpy as np

A1 = np.array([[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0]], float)
B1 = np.array([[0, 1], [0, 0], [1, 0], [0, 1]], float)
C1 = np.array([[1, 0, 0, 0]], float)
A2 = np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0]], float)
B2 = np.array([[0], [0], [1]], float)
C2 = np.array([[1, 0, 0]], float)
A3 = np.array([[-1, 0, 0, -1, 0], [0, 0, 1, 1, 0], [0, 1, -1, 1, 0], [0, 0, 0, 1, 1],
               [-1, 1, 0, 1, 1]], float)
B3 = np.array([[0, 0], [0, 0], [0, 1], [0, 0], [1, 0]], float)
C3 = np.array([[0, 0, 0, 1, 0]], float)
AGENTS = {"a1": (A1, B1, C1), "a2": (A2, B2, C2), "a3": (A3, B3, C3)}

AT = np.array([[0, 1, 0], [0, 0, 1], [0, -1, 0]], float)
BT = np.array([[0], [0], [1]], float)
CT = np.array([[1, 0, 0]], float)
F_PAPER = np.array([[30], [30], [10]], float)


# A discrete-time problem used by test_sim and test_tune: target eigenvalues 1, e^{+-0.3j}
# (omega_max = 0.3), a quadruple integrator and a Jordan block at 1 measured through Cm.
_c = float(1 + 2 * np.cos(0.3))
DISCRETE_HEAD = f"""
time = "discrete"
tau_bar = 3
[target]
A = [[0, 1, 0], [0, 0, 1], [1, {-_c!r}, {_c!r}]]
B = [[0], [0], [1]]
C = [[1, 0, 0]]
[agents.a1]
A = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0, 0, 0, 0]]
B = [[0, 1], [0, 0], [1, 0], [0, 1]]
C = [[1, 0, 0, 0]]
[agents.a2]
A = [[1, 1, 0], [0, 1, 1], [0, 0, 1]]
B = [[0], [0], [1]]
C = [[1, 0, 0]]
Cm = [[1, 0, 0], [0, 0, 1]]
"""


#: a network of four agents of the discrete problem (test_sim and test_warnings simulate it)
DISCRETE_NETWORK = """
[network]
agents = ["a1", "a2", "a1", "a2"]
edges = [[3, 0, 1.0], [0, 1, 0.5], [1, 2, 2.0], [2, 3, 1.0], [0, 2, 1.0]]
delays = [0, 1, 2, 3]
[simulation]
T = 400
seed = 4
"""


#: a small valid scenario (three a2-type agents on a path) for the loader's tests
SMALL_SCENARIO = """
name = "t"
time = "continuous"
tau_bar = 0.6
[target]
A = [[0, 1, 0], [0, 0, 1], [0, -1, 0]]
B = [[0], [0], [1]]
C = [[1, 0, 0]]
[agents.a2]
A = [[0, 1, 0], [0, 0, 1], [0, 0, 0]]
B = [[0], [0], [1]]
C = [[1, 0, 0]]
[network]
agents = ["a2", "a2", "a2"]
edges = [[0, 1, 1.0], [1, 2, 1.0]]
delays = [0.1, 0.2, 0.3]
[simulation]
T = 10.0
"""
