"""One agent's whole sample as one compiled C function (issue 11): the fused step.

The symbolic design of an agent (f, G, alpha, beta or alpha_check, Pi, the xi map, the compensators
of eq. 8) is printed once to C by sympy (common subexpressions eliminated, constants as exact
``%.17g`` literals), compiled with the system C compiler into a shared library and loaded with
:mod:`ctypes`. One call does a whole sample: ``substeps`` classical RK4 steps with v held, the
linearising feedback u = (u_hat - alpha) / beta (MIMO: the decoupling controller
u = Pi^T (Pi Pi^T)^{-1} (u_check - alpha_check)) at every stage, and the compensator. The arithmetic
is that of :class:`~consensus_core.simulation.agent_step.AgentStepper`'s numpy path in the same
order (the two agree to round-off); every engine (agent node, reference, batch) calls the same
library, so they agree with each other bit for bit.

Every agent class the library supports is covered: SISO affine, SISO general (augmented, Thm 3:
the input is a state and the feedback sets w = u'), MIMO affine with p channels.

Compiled libraries are cached in ``$CONSENSUS_CACHE_DIR`` (default
``${XDG_CACHE_HOME:-~/.cache}/consensus_agent/compiled``) under the SHA-256 of the generated source,
the compiler and its flags, so later processes load them without compiling. ``CONSENSUS_STEP``
selects the engine: ``auto`` (default: compiled when a C compiler works, else the numpy path with
one warning), ``compiled`` (a missing compiler is a :class:`~consensus_core.errors.CompilationError`)
or ``numpy``. ``CC`` names the compiler (default ``cc``).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import CompilationError
from ..lazy import lazy_module

sp = lazy_module("sympy")  # only to generate a step's C source (a cache miss), never to load one

__all__ = ["CompiledAgent", "generate_c", "compile_agent", "load_compiled", "step_engine", "cache_dir",
           "CFLAGS"]

#: Flags of every build. No -ffast-math: IEEE semantics, and no contraction into FMA, so the
#: arithmetic is the one written (and the same on every x86-64 / aarch64 machine).
CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno", "-std=c99")

ENGINES = ("auto", "compiled", "numpy")
_WARNED: set[str] = set()


def step_engine() -> str:
    """``CONSENSUS_STEP`` (auto, compiled or numpy; default auto).

    Raises
    ------
    CompilationError
        Any other value.
    """
    val = os.environ.get("CONSENSUS_STEP", "auto").strip().lower() or "auto"
    if val not in ENGINES:
        raise CompilationError(f"expected CONSENSUS_STEP one of {', '.join(ENGINES)}, found {val!r}")
    return val


def cache_dir() -> Path:
    """Where compiled agent libraries are kept (``CONSENSUS_CACHE_DIR`` or the user cache)."""
    env = os.environ.get("CONSENSUS_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "consensus_agent" / "compiled"


# ---------------------------------------------------------------- code generation
_PRINTER = None


def _printer():
    """C99 with small integer powers as products (x**5 -> x*x*x*x*x; pow() is a library call); the
    class is made on first use (it imports sympy's C printer)."""
    global _PRINTER
    if _PRINTER is None:
        from sympy.printing.c import C99CodePrinter  # noqa: PLC0415

        class _Printer(C99CodePrinter):
            def _print_Pow(self, expr):
                b, e = expr.as_base_exp()
                if e.is_Integer and 2 <= int(e) <= 8:
                    base = self.parenthesize(b, 100)
                    return "(" + "*".join([base] * int(e)) + ")"
                if e.is_Integer and -8 <= int(e) <= -1:
                    base = self.parenthesize(b, 100)
                    return "(1.0/(" + "*".join([base] * -int(e)) + "))"
                return super()._print_Pow(expr)

        _PRINTER = _Printer
    return _PRINTER()


def _lit(x: float) -> str:
    """A double literal that parses back to exactly x."""
    x = float(x)
    if not np.isfinite(x):
        raise CompilationError(f"expected finite design constants, found {x!r}")
    s = repr(x)
    return s if ("." in s or "e" in s or "n" in s) else s + ".0"


@dataclass(frozen=True)
class _Layout:
    n: int                      # integrated plant states (augmented input included)
    q: int                      # compensator states (all channels)
    p: int                      # output channels
    m: int                      # plant inputs
    r: int                      # length of xi_i (kappa_i)
    xi_hat_len: int             # length of xi_hat_i (sum over channels of r_l)

    @property
    def dim(self) -> int:
        return self.n + self.q


def _expressions(agent):
    """(symbols, f, G (n x m, row-major), alpha (p), Pi (p x m, row-major), xi, outputs) of the
    integrated (augmented when general) affine agent."""
    from ..models.augmentation import augment

    spec = agent.spec if agent.spec.affine else augment(agent.spec)
    lin = agent.lin
    X = tuple(spec.symbols)
    G = spec.input_matrix
    alpha = list(lin.alpha_expr) if lin.mimo else [lin.alpha_expr]
    Pi = list(lin.beta_expr) if lin.mimo else [lin.beta_expr]
    exprs = dict(f=list(spec.f), G=list(G), alpha=alpha, Pi=Pi, xi=list(lin.xi_exprs), h=list(spec.outputs))
    allowed = set(X)
    for key, es in exprs.items():
        for e in es:
            extra = sp.sympify(e).free_symbols - allowed
            if extra:
                raise CompilationError(f"agent {agent.name!r}: expected {key} in the states {list(spec.states)} "
                                       f"only, found free symbols {sorted(map(str, extra))}")
    return X, exprs


def _assign_block(printer, X, groups, prefix: str, indent: str = "    ") -> list[str]:
    """C statements that evaluate the named expression groups of state ``X`` (CSE over all of them);
    group g's k-th value goes to ``g[k]``."""
    names, flat = [], []
    for g, es in groups:
        for k, e in enumerate(es):
            names.append(f"{g}[{k}]")
            flat.append(sp.sympify(e))
    subs = {s: sp.Symbol(f"{prefix}[{k}]") for k, s in enumerate(X)}
    flat = [e.xreplace(subs) for e in flat]
    reps, reduced = sp.cse(flat, symbols=sp.numbered_symbols("c_"), optimizations="basic")
    lines = [f"{indent}const double {printer.doprint(s)} = {printer.doprint(v)};" for s, v in reps]
    lines += [f"{indent}{nm} = {printer.doprint(e)};" for nm, e in zip(names, reduced)]
    return lines


def _dot(row, vec: str, offset: int = 0) -> str:
    """sum_k row[k] vec[offset + k] over the non-zero entries, left to right ("0.0" when none)."""
    terms = [f"{_lit(c)}*{vec}[{offset + k}]" for k, c in enumerate(np.asarray(row, dtype=float).ravel()) if c != 0.0]
    return " + ".join(terms) if terms else "0.0"


def generate_c(agent, *, h: float, substeps: int) -> str:
    """The C source of one agent's fused sample (see the module docstring).

    Exported functions (``s`` = [x; phi] of length n + q, ``v`` of length p, row-major batches of M):
    ``int cs_step(const double *s, const double *v, double *out)`` (returns 1 when ``out`` is all
    finite), ``long cs_step_batch(const double *S, const double *V, double *OUT, long M)`` (returns the
    first run with a non-finite state, or -1), ``cs_xi_hat``, ``cs_output``, ``cs_plant_input`` and
    ``cs_xi_hat_batch``, ``cs_output_batch``.
    """
    from ..models.frozen import thaw_all  # noqa: PLC0415

    agent = thaw_all(agent)   # a design loaded from a design file holds the expressions as text
    lin = agent.lin
    comps = agent.comps
    X, ex = _expressions(agent)
    n, m, p = lin.n, lin.m, len(comps)
    r = len(ex["xi"])
    q = sum(c.order for c in comps)
    rs = lin.rs or (lin.r,)
    L = _Layout(n=n, q=q, p=p, m=m, r=r, xi_hat_len=sum(c.r for c in comps))
    D = L.dim
    pr = _printer()
    dt = float(h) / int(substeps)
    xi_off = np.concatenate([[0], np.cumsum(rs)]).astype(int)
    phi_off = np.concatenate([[0], np.cumsum([c.order for c in comps])]).astype(int)
    mimo = lin.mimo

    out = [f"/* consensus_agent fused step: agent {agent.name!r}, n={n} q={q} p={p} m={m}, h={_lit(h)}, "
           f"substeps={int(substeps)} (generated; do not edit) */",
           "#include <math.h>", ""]
    # parts(x): F (n), G (n*m), AL (p), PI (p*m), XI (r)
    out += ["static void parts(const double *X, double *F, double *G, double *AL, double *PI, double *XI) {"]
    out += _assign_block(pr, X, [("F", ex["f"]), ("G", ex["G"]), ("AL", ex["alpha"]), ("PI", ex["Pi"]),
                                 ("XI", ex["xi"])], "X")
    out += ["}", ""]
    # u_check / u_hat per channel
    uc = []
    for l, c in enumerate(comps):
        if c.order > 0:
            uc.append(f"    UC[{l}] = s[{n + int(phi_off[l])}];")
        else:
            uc.append(f"    UC[{l}] = ({_dot(c.static_row, 'XI', int(xi_off[l]))}) + v[{l}];")
    # feedback
    if not mimo:
        fb = ["    U[0] = (UC[0] - AL[0]) / PI[0];"]
    else:
        fb = [f"    double e[{p}], Mm[{p * p}], w[{p}];",
              f"    for (int a = 0; a < {p}; ++a) e[a] = UC[a] - AL[a];",
              f"    for (int a = 0; a < {p}; ++a) for (int b = 0; b < {p}; ++b) {{",
              "        double acc = 0.0;",
              f"        for (int j = 0; j < {m}; ++j) acc += PI[a*{m} + j] * PI[b*{m} + j];",
              f"        Mm[a*{p} + b] = acc;",
              "    }"]
        if p == 1:
            fb += ["    w[0] = e[0] / Mm[0];"]
        elif p == 2:  # Cramer's rule, as decoupling_input
            fb += ["    const double det = Mm[0]*Mm[3] - Mm[1]*Mm[2];",
                   "    w[0] = (Mm[3]*e[0] - Mm[1]*e[1]) / det;",
                   "    w[1] = (Mm[0]*e[1] - Mm[2]*e[0]) / det;"]
        else:  # Gaussian elimination with partial pivoting (as LAPACK's gesv)
            fb += [f"    for (int c = 0; c < {p}; ++c) {{",
                   "        int piv = c; double best = fabs(Mm[c*%d + c]);" % p,
                   f"        for (int a = c + 1; a < {p}; ++a) if (fabs(Mm[a*{p} + c]) > best) {{ best = fabs(Mm[a*{p} + c]); piv = a; }}",
                   f"        if (piv != c) {{ for (int b = 0; b < {p}; ++b) {{ double t = Mm[c*{p} + b]; Mm[c*{p} + b] = Mm[piv*{p} + b]; Mm[piv*{p} + b] = t; }} double t = e[c]; e[c] = e[piv]; e[piv] = t; }}",
                   f"        for (int a = c + 1; a < {p}; ++a) {{ const double fct = Mm[a*{p} + c] / Mm[c*{p} + c];",
                   f"            for (int b = c; b < {p}; ++b) Mm[a*{p} + b] -= fct * Mm[c*{p} + b]; e[a] -= fct * e[c]; }}",
                   "    }",
                   f"    for (int a = {p} - 1; a >= 0; --a) {{ double acc = e[a];",
                   f"        for (int b = a + 1; b < {p}; ++b) acc -= Mm[a*{p} + b] * w[b]; w[a] = acc / Mm[a*{p} + a]; }}"]
        fb += [f"    for (int j = 0; j < {m}; ++j) {{ double acc = 0.0;",
               f"        for (int a = 0; a < {p}; ++a) acc += PI[a*{m} + j] * w[a]; U[j] = acc; }}"]
    # dx = f + G u; dphi per dynamic channel
    dyn = []
    for i in range(n):
        gu = " + ".join(f"G[{i * m + j}]*U[{j}]" for j in range(m))
        dyn.append(f"    ds[{i}] = F[{i}] + ({gu});" if m > 1 else f"    ds[{i}] = F[{i}] + G[{i}]*U[0];")
    for l, c in enumerate(comps):
        o = c.order
        for a in range(o):
            terms = [_dot(c.D[a], "XI", int(xi_off[l])), _dot(c.E[a], "s", n + int(phi_off[l]))]
            gcoef = float(c.G[a, 0])
            gv = f"{_lit(gcoef)}*v[{l}]" if gcoef != 0.0 else "0.0"
            dyn.append(f"    ds[{n + int(phi_off[l]) + a}] = (({terms[0]}) + ({terms[1]})) + {gv};")
    body_common = [f"    double F[{n}], G[{n * m}], AL[{p}], PI[{p * m}], XI[{r}], UC[{p}], U[{m}];",
                   "    parts(s, F, G, AL, PI, XI);"] + uc
    out += ["static void deriv(const double *s, const double *v, double *ds) {"] + body_common + fb + dyn + ["}", ""]
    # plant input at s with v (affine: the feedback; augmented: the input state)
    out += ["void cs_plant_input(const double *s, const double *v, double *u) {"]
    if agent.augmented:
        out += [f"    (void)v; u[0] = s[{agent.n_x}];"]
    else:
        out += body_common + fb + [f"    for (int j = 0; j < {m}; ++j) u[j] = U[j];"]
    out += ["}", ""]
    # RK4 over one sample
    out += ["int cs_step(const double *s0, const double *v, double *out) {",
            f"    double s[{D}], k1[{D}], k2[{D}], k3[{D}], k4[{D}], tmp[{D}];",
            f"    const double dt = {_lit(dt)};",
            f"    for (int i = 0; i < {D}; ++i) s[i] = s0[i];",
            f"    for (int it = 0; it < {int(substeps)}; ++it) {{",
            "        deriv(s, v, k1);",
            f"        for (int i = 0; i < {D}; ++i) tmp[i] = s[i] + (0.5 * dt) * k1[i];",
            "        deriv(tmp, v, k2);",
            f"        for (int i = 0; i < {D}; ++i) tmp[i] = s[i] + (0.5 * dt) * k2[i];",
            "        deriv(tmp, v, k3);",
            f"        for (int i = 0; i < {D}; ++i) tmp[i] = s[i] + dt * k3[i];",
            "        deriv(tmp, v, k4);",
            f"        for (int i = 0; i < {D}; ++i) s[i] = s[i] + (dt / 6.0) * (((k1[i] + 2.0 * k2[i]) + 2.0 * k3[i]) + k4[i]);",
            "    }",
            "    int ok = 1;",
            f"    for (int i = 0; i < {D}; ++i) {{ out[i] = s[i]; ok &= isfinite(s[i]) ? 1 : 0; }}",
            "    return ok;",
            "}", ""]
    # xi_hat = [xi^1; phi^1; ...; xi^p; phi^p]
    out += ["void cs_xi_hat(const double *s, double *out) {",
            f"    double F[{n}], G[{n * m}], AL[{p}], PI[{p * m}], XI[{r}];",
            "    parts(s, F, G, AL, PI, XI);"]
    k = 0
    for l, c in enumerate(comps):
        for a in range(rs[l]):
            out.append(f"    out[{k}] = XI[{int(xi_off[l]) + a}];")
            k += 1
        for a in range(c.order):
            out.append(f"    out[{k}] = s[{n + int(phi_off[l]) + a}];")
            k += 1
    out += ["}", ""]
    out += ["void cs_output(const double *s, double *y) {"]
    out += _assign_block(pr, X, [("y", ex["h"])], "s")
    out += ["}", ""]
    # batches: row-major (M, D), (M, p)
    out += ["long cs_step_batch(const double *S, const double *V, double *OUT, long M) {",
            "    long bad = -1;",
            f"    for (long k = 0; k < M; ++k) if (!cs_step(S + k*{D}, V + k*{p}, OUT + k*{D}) && bad < 0) bad = k;",
            "    return bad;",
            "}", "",
            "void cs_xi_hat_batch(const double *S, double *OUT, long M) {",
            f"    for (long k = 0; k < M; ++k) cs_xi_hat(S + k*{D}, OUT + k*{L.xi_hat_len});",
            "}", "",
            "void cs_output_batch(const double *S, double *Y, long M) {",
            f"    for (long k = 0; k < M; ++k) cs_output(S + k*{D}, Y + k*{p});",
            "}", ""]
    return "\n".join(out)


# ---------------------------------------------------------------- compile + cache
def _compiler() -> str | None:
    cc = os.environ.get("CC") or "cc"
    return shutil.which(cc)


def compile_agent(source: str, *, directory: Path | None = None, flags: tuple[str, ...] = CFLAGS) -> tuple[Path, bool]:
    """The shared library of ``source``: (path, compiled_now). Cached under the hash of the source,
    the compiler and the flags (default :data:`CFLAGS`); a concurrent build by another process is
    harmless (atomic rename).

    Raises
    ------
    CompilationError
        No C compiler (``CC`` or ``cc`` on PATH), or the compiler failed (its message included).
    """
    cc = _compiler()
    if cc is None:
        raise CompilationError(f"no C compiler found (CC={os.environ.get('CC') or 'cc'} is not on PATH); install "
                               "one (apt-get install gcc) or set CONSENSUS_STEP=numpy")
    directory = Path(directory) if directory is not None else cache_dir()
    key = hashlib.sha256("\0".join([source, _cc_key(cc, flags)]).encode()).hexdigest()[:24]
    lib = directory / f"agent_{key}.so"
    if lib.exists():
        return lib, False
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CompilationError(f"cannot create the compiled-code cache {directory}: {exc}") from None
    try:
        with tempfile.TemporaryDirectory(dir=directory, prefix=".build-") as tmp:
            src = Path(tmp) / "agent.c"
            src.write_text(source)
            obj = Path(tmp) / "agent.so"
            proc = subprocess.run([cc, *flags, "-o", str(obj), str(src), "-lm"], capture_output=True, text=True)
            if proc.returncode != 0 or not obj.exists():
                raise CompilationError(f"{cc} failed (exit {proc.returncode}) on the generated agent source: "
                                       f"{proc.stderr.strip()[-2000:]}")
            (directory / f"agent_{key}.c").write_text(source)
            os.replace(obj, lib)
    except OSError as exc:
        raise CompilationError(f"cannot build into the compiled-code cache {directory}: {exc}") from None
    return lib, True


_P = ctypes.c_void_p


def _cc_key(cc: str | None, flags: tuple[str, ...] = CFLAGS) -> str:
    """Short hash of the compiler (resolved path), the flags and the machine."""
    return hashlib.sha256("\0".join([os.path.realpath(cc) if cc else "-", " ".join(flags),
                                     platform.machine()]).encode()).hexdigest()[:12]


class CompiledAgent:
    """The loaded fused step of one agent, called on numpy float64 arrays.

    ``compiled_now`` tells whether this load compiled (False: a cached library was loaded).
    """

    def __init__(self, lib_path: Path, *, dim: int, p: int, m: int, xi_hat_len: int, compiled_now: bool):
        self.path = Path(lib_path)
        self.compiled_now = compiled_now
        self.dim, self.p, self.m, self.xi_hat_len = dim, p, m, xi_hat_len
        lib = ctypes.CDLL(str(self.path))
        self._lib = lib
        for name, res in (("cs_step", ctypes.c_int), ("cs_xi_hat", None), ("cs_output", None),
                          ("cs_plant_input", None)):
            fn = getattr(lib, name)
            fn.argtypes = None  # called with the fixed ctypes buffers below only (no per-call conversion)
            fn.restype = res
        for name, res in (("cs_step_batch", ctypes.c_long), ("cs_xi_hat_batch", None), ("cs_output_batch", None)):
            fn = getattr(lib, name)
            fn.argtypes = [_P, _P, _P, ctypes.c_long] if name == "cs_step_batch" else [_P, _P, ctypes.c_long]
            fn.restype = res
        self._step, self._xi, self._out, self._u = lib.cs_step, lib.cs_xi_hat, lib.cs_output, lib.cs_plant_input
        # fixed buffers of the exact sizes for the one-state calls: ctypes arrays (passed as pointers)
        # and numpy views of them (filled / copied out with one slice assignment each)
        self._buf = {k: (ctypes.c_double * size)() for k, size in
                     (("s", dim), ("v", p), ("s_out", dim), ("xi", xi_hat_len), ("y", p), ("u", m))}
        self._np = {k: np.frombuffer(b, dtype=float) for k, b in self._buf.items()}
        self._bs, self._bv = self._buf["s"], self._buf["v"]
        self._s, self._v = self._np["s"], self._np["v"]

    def step(self, s: np.ndarray, v) -> tuple[np.ndarray, bool]:
        """(s(t_k + h), finite) from s(t_k) with v (length p) held."""
        self._s[:] = s
        self._v[:] = v
        ok = self._step(self._bs, self._bv, self._buf["s_out"])
        return self._np["s_out"].copy(), bool(ok)

    def xi_hat(self, s: np.ndarray) -> np.ndarray:
        self._s[:] = s
        self._xi(self._bs, self._buf["xi"])
        return self._np["xi"].copy()

    def output(self, s: np.ndarray) -> np.ndarray:
        self._s[:] = s
        self._out(self._bs, self._buf["y"])
        return self._np["y"].copy()

    def plant_input(self, s: np.ndarray, v) -> np.ndarray:
        self._s[:] = s
        self._v[:] = v
        self._u(self._bs, self._bv, self._buf["u"])
        return self._np["u"].copy()

    # batches: S (M, dim) C-contiguous float64, V (M, p)
    def step_batch(self, S: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, int]:
        """(S_new, first run with a non-finite state or -1)."""
        S = np.ascontiguousarray(S, dtype=float)
        V = np.ascontiguousarray(V, dtype=float)
        out = np.empty_like(S)
        bad = self._lib.cs_step_batch(S.ctypes.data, V.ctypes.data, out.ctypes.data, S.shape[0])
        return out, int(bad)

    def xi_hat_batch(self, S: np.ndarray) -> np.ndarray:
        S = np.ascontiguousarray(S, dtype=float)
        out = np.empty((S.shape[0], self.xi_hat_len))
        self._lib.cs_xi_hat_batch(S.ctypes.data, out.ctypes.data, S.shape[0])
        return out

    def output_batch(self, S: np.ndarray) -> np.ndarray:
        S = np.ascontiguousarray(S, dtype=float)
        out = np.empty((S.shape[0], self.p))
        self._lib.cs_output_batch(S.ctypes.data, out.ctypes.data, S.shape[0])
        return out


def _design_key(agent, h: float, substeps: int) -> str:
    """SHA-256 of everything the generated source is made from: this generator's own code, the
    agent's expressions and compensator constants, h, substeps (so a cached library is found without
    re-running sympy's CSE; any change of the generator or the design is a new key)."""
    lin = agent.lin
    parts = [Path(__file__).read_bytes().hex(), repr(agent.spec.states), agent.spec.input_name,
             repr([str(e) for e in agent.spec.f]), repr([str(e) for e in agent.spec.outputs]),
             repr(None if agent.spec.g is None else [str(e) for e in agent.spec.g]),
             repr([str(e) for e in lin.xi_exprs]), str(lin.alpha_expr), str(lin.beta_expr),
             repr(agent.augmented), repr((lin.n, lin.m, lin.rs, lin.r)), repr(float(h)), repr(int(substeps))]
    for c in agent.comps:
        parts += [repr(c.r_i), repr(c.r), *(np.asarray(a, dtype=float).tobytes().hex()
                                            for a in (c.D, c.E, c.G, c.static_row))]
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()[:24]


def cached_library(link: Path, cc, build) -> tuple[Path, bool]:
    """The library at ``link`` (a design-key shortcut, skipping the C generation) when it exists, else
    ``build()`` (-> (path, compiled now)) and ``link`` made to point at its result (atomically; an
    optimisation only, so a failure to link is ignored). Returns (path, compiled now)."""
    if cc is not None and link.exists():
        return link, False
    path, now = build()
    try:
        tmp = link.parent / f".{link.name}.{os.getpid()}"
        os.link(path, tmp)
        os.replace(tmp, link)
    except OSError:
        pass
    return path, now


def load_compiled(agent, *, h: float, substeps: int, directory: Path | None = None) -> CompiledAgent:
    """Generate, compile (or find in the cache) and load the fused step of one agent.

    The cache is looked up first under the design key (:func:`_design_key`: no sympy work on a hit),
    then, after generating, under the hash of the source (:func:`compile_agent`).

    Raises
    ------
    CompilationError
        No working C compiler, or the design cannot be printed to C.
    """
    directory = Path(directory) if directory is not None else cache_dir()
    cc = _compiler()
    link = directory / f"design_{_design_key(agent, h, substeps)}_{_cc_key(cc)}.so"
    path, now = cached_library(link, cc, lambda: compile_agent(generate_c(agent, h=h, substeps=substeps),
                                                               directory=directory))
    comps = agent.comps
    try:
        return CompiledAgent(path, dim=agent.lin.n + agent.q, p=len(comps), m=agent.lin.m,
                             xi_hat_len=sum(c.r for c in comps), compiled_now=now)
    except OSError as exc:
        raise CompilationError(f"cannot load the compiled step {path}: {exc}") from None


def warn_once(msg: str, *, stacklevel: int = 3) -> None:
    """A RuntimeWarning with ``msg``, once per process (a fallback is said once, not at every agent or run)."""
    if msg not in _WARNED:
        _WARNED.add(msg)
        warnings.warn(msg, RuntimeWarning, stacklevel=stacklevel)


def try_load_compiled(agent, *, h: float, substeps: int, engine: str | None = None) -> CompiledAgent | None:
    """The compiled step per ``engine`` (default ``CONSENSUS_STEP``): None for numpy, or for auto when
    compiling failed (warned once per reason).

    Raises
    ------
    CompilationError
        ``engine`` is not auto / compiled / numpy, or it is compiled and compiling failed.
    """
    if engine is None:
        engine = step_engine()
    elif engine not in ENGINES:
        raise CompilationError(f"expected engine one of {', '.join(ENGINES)}, found {engine!r}")
    if engine == "numpy":
        return None
    try:
        return load_compiled(agent, h=h, substeps=substeps)
    except CompilationError as exc:
        if engine == "compiled":
            raise
        warn_once(f"compiled agent step unavailable, using the numpy step (slower): {exc}", stacklevel=4)
        return None
