"""The test fluid (ISO 4113) as a differentiable equinox module, and its TOML loader.

Thesis section 2.2: density (2.1), isothermal bulk modulus (2.2), dynamic viscosity, vapor
pressure (2.3) and the isentropic temperature rise (2.4). All coefficients are array leaves of
:class:`Fluid` (SI units), so ``jax.grad`` with respect to a ``Fluid`` gives the sensitivity of
any model output to every fluid coefficient. The physics is in :mod:`cyclerail.kernels.fluid`.

Parameter files: ``cyclerail/data/fluid_<name>.toml``, each key either a number or
``{ value = ..., source = "..." }``, the key suffix being the unit; converted to SI once, here.
"""

from __future__ import annotations

import difflib
import tomllib
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

from cyclerail.kernels import fluid as kf

DATA_DIR = Path(__file__).resolve().parent / "data"


class Fluid(eqx.Module):
    """Fluid coefficients (all SI, all differentiable float64 leaves) and property methods.

    Methods take ``p`` in Pa (absolute) and ``T`` in K, broadcast elementwise, and are
    jit/vmap/grad-safe.
    """

    kolade_a: jax.Array  # (8,) a0..a7 of thesis (2.1), SI convention of kernels.fluid
    viscosity_ref_Pa_s: jax.Array  # dynamic viscosity at (reference_pressure_Pa, viscosity_T_ref_K)
    viscosity_T_ref_K: jax.Array
    viscosity_vogel_B_K: jax.Array
    viscosity_vogel_C_K: jax.Array
    viscosity_barus_alpha_per_Pa: jax.Array
    vapor_c1_Pa: jax.Array  # thesis (2.3)
    vapor_c2_K: jax.Array
    isentropic_b1_K_per_Pa: jax.Array  # thesis (2.4)
    isentropic_b2_K_per_Pa2: jax.Array
    molar_mass_kg_per_mol: jax.Array
    reference_pressure_Pa: jax.Array  # initial pressure of (2.4), reference of the viscosity law

    def density(self, p, T):
        """Liquid density ρ(p, T), kg/m³ — thesis (2.1)."""
        return kf.kolade_density(p, T, self.kolade_a)

    def bulk_modulus(self, p, T):
        """Isothermal bulk modulus ρ/(∂ρ/∂p)_T, Pa — thesis (2.2), autodiff of (2.1)."""
        return kf.bulk_modulus(p, T, self.kolade_a)

    def viscosity(self, p, T):
        """Dynamic viscosity μ(p, T), Pa·s (Andrade/Vogel × Barus; replaces the thesis table)."""
        return kf.viscosity(
            p,
            T,
            self.viscosity_ref_Pa_s,
            self.viscosity_T_ref_K,
            self.viscosity_vogel_B_K,
            self.viscosity_vogel_C_K,
            self.viscosity_barus_alpha_per_Pa,
            self.reference_pressure_Pa,
        )

    def kinematic_viscosity(self, p, T):
        """Kinematic viscosity ν = μ/ρ, m²/s."""
        return self.viscosity(p, T) / self.density(p, T)

    def vapor_pressure(self, T):
        """Vapor pressure C1·exp(C2/T), Pa — thesis (2.3)."""
        return kf.vapor_pressure(T, self.vapor_c1_Pa, self.vapor_c2_K)

    def temperature_rise(self, p):
        """Isentropic temperature rise from the reference pressure to ``p``, K — thesis (2.4)."""
        return kf.isentropic_temperature_rise(
            p, self.reference_pressure_Pa, self.isentropic_b1_K_per_Pa, self.isentropic_b2_K_per_Pa2
        )

    def compressed_density(self, p, T0):
        """Density of fuel compressed isentropically from (reference pressure, ``T0``) to ``p``.

        ``ρ(p, T0 + ΔT(p))`` with ΔT from (2.4) — the thesis' way (section 2.2) of getting the
        temperature of compressed fuel. kg/m³.
        """
        return self.density(p, jnp.asarray(T0, dtype=float) + self.temperature_rise(p))

    def compressed_bulk_modulus(self, p, T0):
        """``ρ / (dρ/dp)`` along the isentrope of :meth:`compressed_density`, Pa (autodiff).

        Includes the heating term ``(∂ρ/∂T)_p · dT/dp`` (< 0), hence larger than the isothermal
        :meth:`bulk_modulus` — an isentropic bulk modulus in the thesis' model of (2.1)+(2.4).
        """
        p = jnp.asarray(p, dtype=float)
        T0 = jnp.asarray(T0, dtype=float)
        p, T0 = jnp.broadcast_arrays(p, T0)
        rho, drho = jax.jvp(lambda q: self.compressed_density(q, T0), (p,), (jnp.ones_like(p),))
        return rho / drho

    def vapor_density(self, p, T):
        """Ideal-gas vapor density p·M/(R·T), kg/m³ (gas branch of thesis (2.30))."""
        return kf.vapor_density(p, T, self.molar_mass_kg_per_mol)


# ---------------------------------------------------------------- loader

# TOML key -> (Fluid field, factor, offset, expected length or None for a scalar)
_SCHEMA: dict[str, tuple[str, float, float, int | None]] = {
    "kolade_a": ("kolade_a", 1.0, 0.0, 8),
    "viscosity_ref_mPa_s": ("viscosity_ref_Pa_s", 1e-3, 0.0, None),
    "viscosity_T_ref_C": ("viscosity_T_ref_K", 1.0, 273.15, None),
    "viscosity_vogel_B_K": ("viscosity_vogel_B_K", 1.0, 0.0, None),
    "viscosity_vogel_C_K": ("viscosity_vogel_C_K", 1.0, 0.0, None),
    "viscosity_barus_alpha_1_per_GPa": ("viscosity_barus_alpha_per_Pa", 1e-9, 0.0, None),
    "vapor_c1_Pa": ("vapor_c1_Pa", 1.0, 0.0, None),
    "vapor_c2_K": ("vapor_c2_K", 1.0, 0.0, None),
    "isentropic_b1_K_per_bar": ("isentropic_b1_K_per_Pa", 1e-5, 0.0, None),
    "isentropic_b2_K_per_bar2": ("isentropic_b2_K_per_Pa2", 1e-10, 0.0, None),
    "molar_mass_g_per_mol": ("molar_mass_kg_per_mol", 1e-3, 0.0, None),
    "reference_pressure_bar": ("reference_pressure_Pa", 1e5, 0.0, None),
}


def _resolve(name_or_path: str | Path) -> Path:
    path = Path(name_or_path)
    if isinstance(name_or_path, Path) or path.suffix == ".toml" or len(path.parts) > 1:
        return path
    return DATA_DIR / f"fluid_{name_or_path}.toml"


def load_fluid(name_or_path: str | Path = "iso4113") -> tuple[Fluid, dict[str, str]]:
    """Load a fluid parameter file; returns ``(Fluid, {key: provenance})``.

    ``name_or_path`` is a name (``"iso4113"`` → ``cyclerail/data/fluid_iso4113.toml``) or a path to
    a ``.toml`` file. Raises ``ValueError`` for an unknown key (naming the closest valid key), a
    missing key, or a malformed value; ``FileNotFoundError`` if the file does not exist.
    """
    path = _resolve(name_or_path)
    with path.open("rb") as fh:
        raw = tomllib.load(fh)

    for key in raw:
        if key not in _SCHEMA:
            close = difflib.get_close_matches(key, list(_SCHEMA), n=1, cutoff=0.0)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{path}: unknown key {key!r}{hint}")
    missing = [k for k in _SCHEMA if k not in raw]
    if missing:
        raise ValueError(f"{path}: missing key(s) {', '.join(map(repr, missing))}")

    fields: dict[str, jax.Array] = {}
    provenance: dict[str, str] = {}
    for key, (field, factor, offset, length) in _SCHEMA.items():
        entry = raw[key]
        if isinstance(entry, dict):
            extra = set(entry) - {"value", "source"}
            if "value" not in entry or extra:
                raise ValueError(
                    f"{path}: {key!r} must be a number or {{ value = ..., source = \"...\" }}"
                    + (f" (unexpected {sorted(extra)})" if extra else " (no 'value')")
                )
            value, source = entry["value"], str(entry.get("source", ""))
        else:
            value, source = entry, ""
        if length is None:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{path}: {key!r} must be a number, got {value!r}")
        elif not (
            isinstance(value, list)
            and len(value) == length
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        ):
            raise ValueError(f"{path}: {key!r} must be a list of {length} numbers")
        fields[field] = jnp.asarray(value, dtype=jnp.float64) * factor + offset
        provenance[key] = source
    return Fluid(**fields), provenance


# ---------------------------------------------------------------- paper (2): K(P, T) alternative

class PaperBulkFluid(eqx.Module):
    """A fluid whose bulk modulus is the paper's form (2) ``K(P,T) = F_t(T) tanh(P/a) + F_p(P)``
    (:func:`cyclerail.kernels.rail_bulk.paper_bulk_modulus`); every other property (density,
    viscosity, vapor pressure, isentrope) is the ``base`` fluid's.

    Select it for a model run by replacing the parameter pytree's fluid
    (:func:`with_paper_bulk_modulus`): the mean-value and cycle models take the line and rail
    (and LP) bulk modulus from ``params.fluid.bulk_modulus`` — paper (1)'s ``K/V`` — so they use
    (2) without any change. Note: the density stays the base law, so ``K`` is not exactly
    ``ρ/(∂ρ/∂p)`` of that density (the paper's model, (1), is written in volume flows and needs
    only K). Coefficients: SI leaves, differentiable (fit or calibrate them).
    """

    base: Fluid
    t0_Pa: jax.Array
    t1_Pa_per_K: jax.Array
    T_ref_K: jax.Array
    a_Pa: jax.Array
    k0_Pa: jax.Array
    k1: jax.Array

    def bulk_modulus(self, p, T):
        """Bulk modulus (Pa) — paper (2)."""
        from cyclerail.kernels.rail_bulk import paper_bulk_modulus

        return paper_bulk_modulus(p, T, self.t0_Pa, self.t1_Pa_per_K, self.T_ref_K, self.a_Pa, self.k0_Pa, self.k1)

    def density(self, p, T):
        return self.base.density(p, T)

    def viscosity(self, p, T):
        return self.base.viscosity(p, T)

    def kinematic_viscosity(self, p, T):
        return self.base.kinematic_viscosity(p, T)

    def vapor_pressure(self, T):
        return self.base.vapor_pressure(T)

    def temperature_rise(self, p):
        return self.base.temperature_rise(p)

    def compressed_density(self, p, T0):
        return self.base.compressed_density(p, T0)

    def compressed_bulk_modulus(self, p, T0):
        return self.base.compressed_bulk_modulus(p, T0)

    def vapor_density(self, p, T):
        return self.base.vapor_density(p, T)

    def coefficients(self) -> dict:
        return {k: float(getattr(self, k)) for k in ("t0_Pa", "t1_Pa_per_K", "T_ref_K", "a_Pa", "k0_Pa", "k1")}


def fit_paper_bulk_modulus(fluid: Fluid, p_bar=(1.0, 3000.0), T_C=(20.0, 120.0), n: int = 25,
                           T_ref_C: float = 40.0) -> tuple[PaperBulkFluid, dict]:
    """Fit the coefficients of paper (2) to ``fluid.bulk_modulus`` on an ``n × 6`` grid over
    ``p_bar`` × ``T_C`` (least squares on the relative error, ``optimistix.LevenbergMarquardt``;
    ``a`` and the scales positive through logs). Returns the :class:`PaperBulkFluid` and a dict
    with the max and RMS relative error on the grid."""
    import optimistix as optx

    p = jnp.linspace(p_bar[0], p_bar[1], n) * 1e5
    T = jnp.linspace(T_C[0], T_C[1], 6) + 273.15
    P, TT = jnp.meshgrid(p, T, indexing="ij")
    K = fluid.bulk_modulus(P, TT)
    T_ref = T_ref_C + 273.15
    K0 = fluid.bulk_modulus(jnp.asarray(p_bar[0] * 1e5), jnp.asarray(T_ref))
    from cyclerail.kernels.rail_bulk import paper_bulk_modulus

    def model(th):
        return paper_bulk_modulus(P, TT, th[0] * K0, th[1] * K0 / 100.0, T_ref, jnp.exp(th[2]) * 1e7, th[3] * K0, th[4])

    def resid(th, _):
        return (model(th) - K) / K

    th0 = jnp.asarray([0.3, -0.3, 0.0, 0.8, 10.0])
    sol = optx.least_squares(resid, optx.LevenbergMarquardt(rtol=1e-10, atol=1e-12), th0, max_steps=400, throw=False)
    th = sol.value
    r = resid(th, None)
    out = PaperBulkFluid(base=fluid, t0_Pa=th[0] * K0, t1_Pa_per_K=th[1] * K0 / 100.0, T_ref_K=jnp.asarray(T_ref),
                         a_Pa=jnp.exp(th[2]) * 1e7, k0_Pa=th[3] * K0, k1=th[4])
    return out, {"max_rel_error": float(jnp.max(jnp.abs(r))), "rms_rel_error": float(jnp.sqrt(jnp.mean(r**2))),
                 "converged": bool(sol.result == optx.RESULTS.successful)}


def with_paper_bulk_modulus(params, **fit_kw):
    """The SI parameter pytree with its fluid replaced by the paper-(2) fit of its own fluid
    (:func:`fit_paper_bulk_modulus`). Returns ``(params, fit_info)``."""
    P = getattr(params, "params", params)
    base = P.fluid.base if isinstance(P.fluid, PaperBulkFluid) else P.fluid
    fl, info = fit_paper_bulk_modulus(base, **fit_kw)
    return eqx.tree_at(lambda q: q.fluid, P, fl), info
