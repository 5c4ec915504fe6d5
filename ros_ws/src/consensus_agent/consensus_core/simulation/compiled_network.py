"""The whole Monte Carlo network sample loop as one compiled C function (issue 11, "fast Monte Carlo").

:mod:`.compiled_step` compiles one agent's fused sample. This module puts the fused samples of all
N agents of a SISO network into one C file, each agent's functions renamed with a prefix
(``a<i>_cs_step`` ...), and adds a driver ``cs_net_run`` that runs, per Monte Carlo run and without
returning to Python,

1. xi_hat_i(t_k) and y_i(t_k) of every agent, written straight into the output arrays;
2. the coupling v_i = -mu K sum_j a_ij (xi_hat_i - xi_hat_j) with ``a = A[mode[m, k]]``: the sum over
   j in ascending order over the entries with a_ij != 0, as
   :func:`~consensus_core.simulation.agent_step.cooperative_input` does, then
   ``K xi = K_0 acc_0 + K_1 acc_1 + ...`` left to right and ``v_i = (-mu) * (K acc)``;
3. every agent's fused sample (the same code as the agent's own library: the same bits).

The product ``K acc`` is the only operation written differently from the numpy engines (numpy's
matrix product may sum in another order or fuse multiply-adds), so a run agrees with
:func:`~consensus_core.simulation.reference.simulate_reference` to round-off, as the per-agent
engine did. Runs are independent, so the runs can be split over threads (``cs_net_run`` on a slice
of runs; ctypes releases the GIL during the call) without changing a bit.

The library is built and cached as an agent's (:func:`.compiled_step.compile_agent`: the system
``cc``, keyed by the hash of the source and the flags), with ``-O3`` in place of ``-O2``
(:data:`NETWORK_CFLAGS`; IEEE arithmetic either way). A design-key link (the agents'
design keys, this file, N and r) lets a later process skip the sympy printing.
"""

from __future__ import annotations

import ctypes
import hashlib
import re
from pathlib import Path

import numpy as np

from ..errors import CompilationError
from . import compiled_step as cs

__all__ = ["CompiledNetwork", "generate_network_c", "lane_functions", "load_network", "LANES", "NETWORK_CFLAGS"]

#: The agent flags with -O3 instead of -O2: still IEEE arithmetic as written (no -ffast-math, no FMA
#: contraction), so the same bits as the agents' -O2 libraries; measured about 1.25x faster here
#: (docs/performance.md).
NETWORK_CFLAGS = tuple("-O3" if f == "-O2" else f for f in cs.CFLAGS)

#: The per-agent symbols that are renamed per agent in the network file.
_SYMBOLS = ("parts", "deriv", "cs_plant_input", "cs_step", "cs_xi_hat", "cs_output", "cs_step_batch",
            "cs_xi_hat_batch", "cs_output_batch", "parts_v", "deriv_v", "cs_step_v")

#: Runs advanced together by the lane driver: W doubles in one GCC vector (``vector_size``), one lane per
#: run; elementwise IEEE operations, so each lane gets the bits of the scalar code.
LANES = 4

_FUNC = re.compile(r"^(static void parts|static void deriv|int cs_step)\(")
_CALL = re.compile(r"\b(?!bc\b)[A-Za-z_]\w*\s*\(")
_VECTOR_REF = re.compile(r"\b(X|s|s0|v|tmp|k[1-4]|F|G|AL|PI|XI|UC|U|ds|c_\d+)\b")
_ASSIGN = re.compile(r"^(\s*)(const double (c_\d+)|[A-Za-z_]\w*\[\d+\]) = (.*);$")


def lane_functions(agent_source: str) -> str | None:
    """``parts_v``, ``deriv_v`` and ``cs_step_v`` of one agent: its ``parts``, ``deriv`` and ``cs_step``
    (:func:`.compiled_step.generate_c`) with every state-dependent double a vector ``vd`` of
    :data:`LANES` runs, constants broadcast (``bc``), the same operations in the same order.

    None when the agent's code is not plain arithmetic (a call such as ``pow`` or ``sin``, a
    conditional, the MIMO feedback's loops): the network then runs the scalar driver.
    """
    blocks, cur = {}, None
    for line in agent_source.splitlines():
        m = _FUNC.match(line)
        if m:
            cur = m.group(1).split()[-1]
            blocks[cur] = []
            continue
        if cur is not None:
            if line == "}":
                cur = None
            else:
                blocks[cur].append(line)
    if set(blocks) != set(_LANE_HEADERS):
        return None
    out = []
    for name, header in _LANE_HEADERS.items():
        lines = [_lane_line(name, line) for line in blocks[name]]
        if None in lines:
            return None
        out += [header, *(ln for ln in lines if ln), "}", ""]
    text = "\n".join(out)
    return None if "?" in text or "isfinite" in text else text


#: the lane versions' signatures, in the order they are emitted
_LANE_HEADERS = {
    "parts": "static inline void parts_v(const vd *X, vd *F, vd *G, vd *AL, vd *PI, vd *XI) {",
    "deriv": "static inline void deriv_v(const vd *s, const vd *v, vd *ds) {",
    "cs_step": "static inline void cs_step_v(const vd *s0, const vd *v, vd *out) {",
}


def _lane_line(block: str, line: str) -> str | None:
    """One line of ``block`` (parts, deriv, cs_step) in its lane version; "" drops it, None: not translatable."""
    st = line.strip()
    if block == "deriv" and st.startswith("double F["):
        return line.replace("double", "vd", 1)
    if block == "deriv" and st == "parts(s, F, G, AL, PI, XI);":
        return line.replace("parts(", "parts_v(", 1)
    if block != "cs_step":
        return _vector_assignment(line)
    if st.startswith("double s["):
        return line.replace("double", "vd", 1)
    if "isfinite" in st:          # the finiteness check: the lane driver does it per lane
        new = line.replace("{ out[i] = s[i]; ok &= isfinite(s[i]) ? 1 : 0; }", "out[i] = s[i];")
        return new if new != line else None
    if st.startswith(("const double dt = ", "for (int ")):
        return line
    if st.startswith("deriv(") or st == "}":
        return line.replace("deriv(", "deriv_v(", 1)
    return "" if st in ("int ok = 1;", "return ok;") else None


def _vector_assignment(line: str) -> str | None:
    """One generated assignment with vector temporaries; a state-free right-hand side broadcast."""
    m = _ASSIGN.match(line)
    if m is None or _CALL.search(m.group(4)):
        return None
    indent, lhs, temp, rhs = m.groups()
    if temp is not None:
        lhs = f"const vd {temp}"
    if not _VECTOR_REF.search(rhs):
        rhs = f"bc({rhs})"
    return f"{indent}{lhs} = {rhs};"


def generate_network_c(agent_sources: list[str], dims: list[int], r: int, *, lanes: int | None = LANES) -> str:
    """The C source: every agent's fused sample (renamed ``a<i>_*``) and the driver ``cs_net_run``.

    ``long cs_net_run(const double *S0, const long long *MODES, const double *A, const double *K,
    double mu, double *Y, double *XH, long M, long K1, long long *BAD)``: ``S0`` (M, sum_i dim_i) the
    packed initial states, ``MODES`` (M, K1) the mode per sample, ``A`` (ell, N, N) the adjacencies,
    ``K`` (r,) the gain row; writes ``Y`` (M, K1, N) and ``XH`` (M, K1, N, r); ``BAD`` (M, 2) gets, per
    run, (sample k, agent i) of the first non-finite state or (-1, -1). Returns the number of failed runs.

    With ``lanes`` (and every agent's code plain arithmetic, :func:`lane_functions`) the runs go in
    blocks of ``lanes``: the agents' samples of a block are one vector computation, everything else
    (xi_hat, y, the coupling, the finiteness check) per run as in the scalar driver, which runs the
    remaining M mod ``lanes`` runs. ``lanes=None``: the scalar driver only.
    """
    N = len(agent_sources)
    offs = np.concatenate([[0], np.cumsum(dims)]).astype(int)
    D = int(offs[-1])
    lane_src = [lane_functions(src) for src in agent_sources] if lanes else []
    W = int(lanes) if lanes and all(x is not None for x in lane_src) else 0
    out = ["/* consensus_agent fused network sample loop (generated; do not edit) */",
           "#include <math.h>", ""]
    if W:
        out += [f"typedef double vd __attribute__((vector_size({8 * W})));",
                f"static inline vd bc(double x) {{ vd r; for (int w = 0; w < {W}; ++w) r[w] = x; return r; }}", ""]
    for i, src in enumerate(agent_sources):
        out += [f"#define {s} a{i}_{s}" for s in _SYMBOLS]
        out += [src, ""]
        if W:
            out += [lane_src[i], ""]
        out += [f"#undef {s}" for s in _SYMBOLS]
        out.append("")

    def coupling(indent: str, xh: str, mode: str, v: str) -> list[str]:
        return [f"{indent}const double *a = A + {mode}*{N * N};",
                f"{indent}for (int i = 0; i < {N}; ++i) {{",
                f"{indent}    double acc[{r}];",
                f"{indent}    for (int l = 0; l < {r}; ++l) acc[l] = 0.0;",
                f"{indent}    for (int j = 0; j < {N}; ++j) {{",
                f"{indent}        const double aij = a[i*{N} + j];",
                f"{indent}        if (j == i || aij == 0.0) continue;",
                f"{indent}        for (int l = 0; l < {r}; ++l) acc[l] += aij * ({xh}[i*{r} + l] - {xh}[j*{r} + l]);",
                f"{indent}    }}",
                f"{indent}    double kx = K[0] * acc[0];",
                f"{indent}    for (int l = 1; l < {r}; ++l) kx += K[l] * acc[l];",
                f"{indent}    {v} = (-mu) * kx;",
                f"{indent}}}"]

    def record(indent: str, state: str, run: str) -> list[str]:
        """xi_hat_i and y_i of every agent at sample k of run ``run`` from ``state``: into ``xh`` and Y, XH."""
        lines = [f"{indent}double *y = Y + ({run}*K1 + k)*{N};",
                 f"{indent}double *x = XH + ({run}*K1 + k)*{N * r};"]
        for i in range(N):
            lines += [f"{indent}a{i}_cs_xi_hat({state} + {offs[i]}, xh + {i * r});",
                      f"{indent}a{i}_cs_output({state} + {offs[i]}, y + {i});"]
        return lines + [f"{indent}for (int c = 0; c < {N * r}; ++c) x[c] = xh[c];"]

    args = ("const double *S0, const long long *MODES, const double *A, const double *K, double mu, "
            "double *Y, double *XH, long M, long K1, long long *BAD")
    out += [f"static long net_scalar({args}) {{",
            "    long failed = 0;",
            "    for (long m = 0; m < M; ++m) {",
            f"        double s[{D}], sn[{D}], xh[{N * r}], v[{N}];",
            f"        for (int c = 0; c < {D}; ++c) s[c] = S0[m*{D} + c];",
            "        BAD[2*m] = -1; BAD[2*m + 1] = -1;",
            "        for (long k = 0; k < K1; ++k) {"]
    out += record("            ", "s", "m")
    out += ["            if (k == K1 - 1) break;"]
    out += coupling("            ", "xh", "MODES[m*K1 + k]", "v[i]")
    out += ["            int bad = -1;"]
    for i in range(N):
        out.append(f"            if (!a{i}_cs_step(s + {offs[i]}, v + {i}, sn + {offs[i]}) && bad < 0) bad = {i};")
    out += ["            if (bad >= 0) { BAD[2*m] = k; BAD[2*m + 1] = bad; ++failed; break; }",
            f"            for (int c = 0; c < {D}; ++c) s[c] = sn[c];",
            "        }",
            "    }",
            "    return failed;",
            "}", ""]
    if W:
        # one block of W runs: lane w is run w of the block
        out += [f"static long net_lanes({args}) {{",
                "    (void)M;",
                "    long failed = 0;",
                f"    vd s[{D}], sn[{D}], vv[{N}];",
                f"    int live[{W}], nlive = {W};",
                f"    for (int w = 0; w < {W}; ++w) {{",
                f"        for (int c = 0; c < {D}; ++c) s[c][w] = S0[w*{D} + c];",
                f"        for (int i = 0; i < {N}; ++i) vv[i][w] = 0.0;",
                "        BAD[2*w] = -1; BAD[2*w + 1] = -1; live[w] = 1;",
                "    }",
                "    for (long k = 0; k < K1; ++k) {",
                f"        for (int w = 0; w < {W}; ++w) {{",
                "            if (!live[w]) continue;",
                f"            double sl[{D}], xh[{N * r}];",
                f"            for (int c = 0; c < {D}; ++c) sl[c] = s[c][w];"]
        out += record("            ", "sl", "w")
        out += ["            if (k == K1 - 1) continue;"]
        out += coupling("            ", "xh", "MODES[w*K1 + k]", "vv[i][w]")
        out += ["        }",
                "        if (k == K1 - 1) break;"]
        for i in range(N):
            out.append(f"        a{i}_cs_step_v(s + {offs[i]}, vv + {i}, sn + {offs[i]});")
        out += [f"        for (int w = 0; w < {W}; ++w) {{",
                "            if (!live[w]) continue;",
                "            int bad = -1;"]
        for i in range(N):
            out.append(f"            for (int c = {offs[i]}; c < {offs[i + 1]} && bad < 0; ++c) if (!isfinite(sn[c][w])) bad = {i};")
        out += ["            if (bad >= 0) { BAD[2*w] = k; BAD[2*w + 1] = bad; ++failed; live[w] = 0; --nlive; }",
                "        }",
                "        if (nlive == 0) break;",
                f"        for (int c = 0; c < {D}; ++c) s[c] = sn[c];",
                "    }",
                "    return failed;",
                "}", ""]
    out += [f"long cs_net_run({args}) {{",
            "    long failed = 0, m = 0;"]
    if W:
        out += [f"    for (; m + {W} <= M; m += {W})",
                f"        failed += net_lanes(S0 + m*{D}, MODES + m*K1, A, K, mu, Y + m*K1*{N}, XH + m*K1*{N * r}, "
                f"{W}, K1, BAD + 2*m);"]
    out += [f"    failed += net_scalar(S0 + m*{D}, MODES + m*K1, A, K, mu, Y + m*K1*{N}, XH + m*K1*{N * r}, "
            "M - m, K1, BAD + 2*m);",
            "    return failed;",
            "}", ""]
    return "\n".join(out)


class CompiledNetwork:
    """The loaded network loop of N SISO agents with state dimensions ``dims`` and xi_hat length r."""

    def __init__(self, lib_path: Path, *, dims: list[int], r: int, compiled_now: bool):
        self.path = Path(lib_path)
        self.dims, self.r, self.N = list(dims), int(r), len(dims)
        self.compiled_now = compiled_now
        lib = ctypes.CDLL(str(self.path))
        fn = lib.cs_net_run
        P = ctypes.c_void_p
        fn.argtypes = [P, P, P, P, ctypes.c_double, P, P, ctypes.c_long, ctypes.c_long, P]
        fn.restype = ctypes.c_long
        self._lib, self._run = lib, fn

    def run(self, S0: np.ndarray, modes: np.ndarray, A: np.ndarray, K: np.ndarray, mu: float,
            y: np.ndarray, xi_hat: np.ndarray, *, threads: int = 1) -> np.ndarray:
        """Fill ``y`` (M, K1, N, 1) and ``xi_hat`` (M, K1, N, r) (C-contiguous float64, written in place)
        from ``S0`` (M, sum dims); return BAD (M, 2): per run (k, i) of the first non-finite state or -1."""
        S0 = np.ascontiguousarray(S0, dtype=np.float64)
        modes = np.ascontiguousarray(modes, dtype=np.int64)
        A = np.ascontiguousarray(A, dtype=np.float64)
        K = np.ascontiguousarray(np.ravel(K), dtype=np.float64)
        M, K1 = modes.shape
        if (S0.shape != (M, sum(self.dims)) or K.shape != (self.r,) or A.ndim != 3 or A.shape[1:] != (self.N, self.N)
                or y.shape != (M, K1, self.N, 1) or xi_hat.shape != (M, K1, self.N, self.r)
                or not (y.flags.c_contiguous and xi_hat.flags.c_contiguous)
                or y.dtype != np.float64 or xi_hat.dtype != np.float64):
            raise ValueError("CompiledNetwork.run: array shapes or layouts do not match the network")
        if modes.size and (modes.min() < 0 or modes.max() >= A.shape[0]):
            raise ValueError("CompiledNetwork.run: a mode outside the adjacency stack")
        bad = np.empty((M, 2), dtype=np.int64)
        D, N, r = S0.shape[1], self.N, self.r

        def chunk(lo: int, hi: int) -> None:
            if hi <= lo:
                return
            self._run(S0.ctypes.data + lo * D * 8, modes.ctypes.data + lo * K1 * 8, A.ctypes.data,
                      K.ctypes.data, float(mu), y.ctypes.data + lo * K1 * N * 8,
                      xi_hat.ctypes.data + lo * K1 * N * r * 8, hi - lo, K1, bad.ctypes.data + lo * 16)

        threads = max(1, min(int(threads), M))
        if threads == 1:
            chunk(0, M)
        else:
            import threading
            edges = np.linspace(0, M, threads + 1).astype(int)
            workers = [threading.Thread(target=chunk, args=(int(a), int(b))) for a, b in zip(edges[:-1], edges[1:])]
            for w in workers:
                w.start()
            for w in workers:
                w.join()
        return bad


def _network_key(agents, h: float, substeps: int, r: int, lanes: int | None) -> str:
    parts = [Path(__file__).read_bytes().hex(), repr(int(r)), repr(lanes)]
    parts += [cs._design_key(a, h, substeps) for a in agents]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:24]


def load_network(agents, *, h: float, substeps: int, r: int, directory: Path | None = None,
                 lanes: int | None = LANES) -> CompiledNetwork:
    """Generate, compile (or find in the cache) and load the network loop of SISO ``agents``
    (``lanes``: see :func:`generate_network_c`).

    Raises
    ------
    CompilationError
        No working C compiler, or the design cannot be printed to C.
    """
    directory = Path(directory) if directory is not None else cs.cache_dir()
    cc = cs._compiler()
    dims = [a.lin.n + a.q for a in agents]
    link = directory / f"network_{_network_key(agents, h, substeps, r, lanes)}_{cs._cc_key(cc, NETWORK_CFLAGS)}.so"
    path, now = cs.cached_library(link, cc, lambda: cs.compile_agent(
        generate_network_c([cs.generate_c(a, h=h, substeps=substeps) for a in agents], dims, r, lanes=lanes),
        directory=directory, flags=NETWORK_CFLAGS))
    try:
        return CompiledNetwork(path, dims=dims, r=r, compiled_now=now)
    except OSError as exc:
        raise CompilationError(f"cannot load the compiled network loop {path}: {exc}") from None
