"""Reference data set for ISO 4113 and the fit of the Kolade coefficients a0..a7 (thesis (2.1)).

The thesis fitted (2.1) to measured ISO 4113 data (its ref. [3], not public) with a GT-FUEL
routine. cyclerail ships instead a **reference data set generated from a documented public
correlation** (:class:`ReferenceCorrelation`, values chosen inside the published ISO 4113 /
diesel-fuel ranges, reasons recorded next to every value) and fits (2.1) to it here, so that the
whole chain is reproducible:

    python -m cyclerail.fitting.fluid_fit [--out DIR] [--bulk-weight W]

writes ``DIR/iso4113_reference.csv`` (the grid p = 1..3000 bar × T = 20..120 °C) and
``DIR/fluid_iso4113.toml`` (the fitted a0..a7 with provenance plus the other fluid coefficients),
and prints the fit residuals. ``DIR`` defaults to the package data folder ``cyclerail/data``.

Fit (float64, optimistix Levenberg-Marquardt), in the SI convention of
:func:`cyclerail.kernels.fluid.kolade_density` (p in Pa, T in K, ρ in kg/m³):

1. variable projection on density: for the four nonlinear parameters
   φ = (ln c(273 K), ln c(420 K), a3, a5), with c(T) = a1·T + a2 the offset inside the power, the
   four linear ones (a0, a4, a6, a7) are solved by linear least squares; LM on φ from a grid of
   starts. Writing c by its (positive) end values keeps the base of the power positive over the
   whole temperature envelope; a4 is scaled by (T/300 K)^a5 for conditioning.
2. polish of all eight coefficients on the joint residual
   ``[ρ_fit - ρ_ref (kg/m³),  W · (β_fit/β_ref - 1)]`` with β from autodiff of (2.1) (thesis
   (2.2)). ``W`` (kg/m³, default 30: 1 % of bulk-modulus error weighs like 0.3 kg/m³ of density)
   trades a little density RMS for a flatter bulk-modulus error — the bulk modulus is what the
   pressure dynamics (2.5) use. ``--bulk-weight 0`` gives the density-only fit.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime
import itertools
import math
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from cyclerail.kernels.fluid import KOLADE_BASE_WIDTH_PA, R_GAS, kolade_density

jax.config.update("jax_enable_x64", True)

DATA_DIR = Path(__file__).resolve().parent.parent / "cyclerail" / "data"
CSV_NAME = "iso4113_reference.csv"
TOML_NAME = "fluid_iso4113.toml"
P_ATM_PA = 101325.0
T0_K = 273.15

#: Grid of the reference data set.
PRESSURES_BAR = np.concatenate([[1.0], np.arange(50.0, 3000.0 + 1e-9, 50.0)])
TEMPERATURES_C = np.arange(20.0, 120.0 + 1e-9, 10.0)

CSV_COLUMNS = (
    "pressure_bar",
    "temperature_C",
    "density_kg_m3",
    "bulk_modulus_GPa",
    "kinematic_viscosity_mm2_s",
    "dynamic_viscosity_mPa_s",
)


@dataclasses.dataclass(frozen=True)
class ReferenceCorrelation:
    """Documented public correlation that generates the ISO 4113 reference data set.

    Density: isothermal Murnaghan equation of state (tangent bulk modulus linear in pressure),

        K_T(p, T) = K0(T) + K1·(p - p_atm)
        ρ(p, T)   = ρ0(T) · (1 + K1·(p - p_atm)/K0(T))^(1/K1)      (exact integral of dρ/dp = ρ/K_T)
        ρ0(T)     = ρ15 · (1 - αv·(T - 15 °C))
        K0(T)     = K0_40 · exp(-b·(T - 40 °C))

    Viscosity: Andrade (Vogel with C = 0) in temperature times Barus in pressure,

        μ(p, T) = μ40 · exp(B/(T - C) - B/(T40 - C)) · exp(α_p·(p - p_atm)),
        μ40 = ν40 · ρ(p_atm, 40 °C),   ν = μ/ρ.
    """

    rho15_kg_m3: float = 825.5
    alpha_v_per_K: float = 8.7e-4
    K0_40_Pa: float = 1.50e9
    K1: float = 10.5
    b_per_K: float = 5.5e-3
    nu40_mm2_s: float = 2.6
    vogel_B_K: float = 1800.0
    vogel_C_K: float = 0.0
    alpha_p_per_Pa: float = 1.2e-8
    p_ref_Pa: float = P_ATM_PA

    def density(self, p_Pa, T_K):
        """ρ(p, T) in kg/m³ (numpy)."""
        tc = np.asarray(T_K, dtype=float) - T0_K
        rho0 = self.rho15_kg_m3 * (1.0 - self.alpha_v_per_K * (tc - 15.0))
        k0 = self.K0_40_Pa * np.exp(-self.b_per_K * (tc - 40.0))
        dp = np.asarray(p_Pa, dtype=float) - self.p_ref_Pa
        return rho0 * (1.0 + self.K1 * dp / k0) ** (1.0 / self.K1)

    def bulk_modulus(self, p_Pa, T_K):
        """Isothermal tangent bulk modulus K_T = ρ/(∂ρ/∂p)_T in Pa (numpy)."""
        tc = np.asarray(T_K, dtype=float) - T0_K
        k0 = self.K0_40_Pa * np.exp(-self.b_per_K * (tc - 40.0))
        return k0 + self.K1 * (np.asarray(p_Pa, dtype=float) - self.p_ref_Pa)

    @property
    def mu40_Pa_s(self) -> float:
        """Dynamic viscosity at 40 °C, 1 atm, Pa·s (= ν40 · ρ(1 atm, 40 °C))."""
        return self.nu40_mm2_s * 1e-6 * float(self.density(self.p_ref_Pa, 40.0 + T0_K))

    def dynamic_viscosity(self, p_Pa, T_K):
        """μ(p, T) in Pa·s (numpy)."""
        T = np.asarray(T_K, dtype=float)
        t40 = 40.0 + T0_K
        B, C = self.vogel_B_K, self.vogel_C_K
        dp = np.asarray(p_Pa, dtype=float) - self.p_ref_Pa
        return self.mu40_Pa_s * np.exp(B / (T - C) - B / (t40 - C) + self.alpha_p_per_Pa * dp)

    def kinematic_viscosity(self, p_Pa, T_K):
        """ν = μ/ρ in m²/s (numpy)."""
        return self.dynamic_viscosity(p_Pa, T_K) / self.density(p_Pa, T_K)


REFERENCE = ReferenceCorrelation()

#: Why each value of the reference correlation was chosen (written into the CSV header).
REFERENCE_REASONS = {
    "rho15_kg_m3": "ISO 4113 specifies 0.820-0.830 g/mL at 15 C; mid-range 0.8255 g/mL",
    "alpha_v_per_K": "thermal expansion of diesel-like fluids 8-9e-4 1/K; ASTM D1250 / API Table 54B "
    "for 787.5-838.5 kg/m3 gives alpha15 = 594.5418/rho15^2 = 8.7e-4 1/K",
    "K0_40_Pa": "isothermal tangent bulk modulus of diesel-like fluids ~1.3-1.6 GPa at 40 C, 1 bar; "
    "1.50 GPa",
    "K1": "pressure slope dK/dp of hydrocarbons ~10-11 (Tait/Murnaghan fits of diesel and ISO 4113 "
    "data); 10.5 -> K_T(2000 bar, 40 C) = 3.60 GPa, inside the 3.5-4 GPa reported near 2000 bar",
    "b_per_K": "temperature coefficient of K0: the speed of sound of diesel-range hydrocarbons falls "
    "~0.27 %/K and Ks = rho c^2 then falls ~0.6 %/K; 0.55 %/K gives K0 = 1.67 GPa at 20 C and 0.97 "
    "GPa at 120 C",
    "nu40_mm2_s": "ISO 4113 specifies 2.45-2.75 mm2/s at 40 C; mid-range 2.6 mm2/s",
    "vogel_B_K": "Andrade slope of diesel-like fluids ln(mu) vs 1/T ~1700-2000 K; 1800 K gives "
    "nu(20 C) = 3.78 mm2/s and nu(100 C) = 1.09 mm2/s at 1 atm",
    "vogel_C_K": "0 K: Andrade form (Vogel with C = 0); adequate over 20-120 C",
    "alpha_p_per_Pa": "Barus pressure-viscosity coefficient of diesel fuels at low pressure "
    "~1e-8..1.5e-8 1/Pa; 1.2e-8 1/Pa (Barus overestimates above ~1500 bar)",
    "p_ref_Pa": "1 atm: rho15 and nu40 are atmospheric-pressure specifications",
}

#: The other fluid coefficients (not fitted): value in the TOML unit, and its provenance.
_DH_VAP_J_PER_MOL = 40.0e3
_PV40_PA = 300.0
VAPOR_C2_K = -_DH_VAP_J_PER_MOL / R_GAS
VAPOR_C1_PA = _PV40_PA * math.exp(-VAPOR_C2_K / (40.0 + T0_K))

REPRESENTATIVE = {
    "vapor_c1_Pa": (
        VAPOR_C1_PA,
        "representative, thesis (2.3) read as Clausius-Clapeyron: C1 = p_v(40 C) * exp(-C2/313.15 K) "
        "with p_v(40 C) = 300 Pa (true vapor pressure of light middle distillates is of order "
        "0.1-1 kPa at 40 C, ISO 4113 flash point ~80 C); p_v = 105 Pa at 20 C, 6.8 kPa at 120 C",
    ),
    "vapor_c2_K": (
        VAPOR_C2_K,
        "representative: C2 = -dH_vap/R with an effective heat of vaporisation of 40 kJ/mol for "
        "the light end of a C10-C16 hydrocarbon cut",
    ),
    "isentropic_b1_K_per_bar": (
        0.016,
        "representative: (dT/dp)_s = T*alpha_v/(rho*cp) = 313 K * 8.7e-4 1/K / (808 kg/m3 * "
        "2000 J/(kg K)) = 1.7e-7 K/Pa ~ 1.6 K per 100 bar at low pressure",
    ),
    "isentropic_b2_K_per_bar2": (
        -1.0e-6,
        "representative: expansivity falls with pressure; slope 1.0 K/100 bar at 3000 bar -> "
        "dT = 1.6, 28, 39 K at 100, 2000, 3000 bar (1.3-1.6 K per 100 bar on average)",
    ),
    "molar_mass_g_per_mol": (
        190.0,
        "representative mean molar mass of ISO 4113 / diesel (~C13-C14 alkanes), used for the "
        "vapor density of thesis (2.30)",
    ),
    "reference_pressure_bar": (
        P_ATM_PA / 1e5,
        "1 atm: initial pressure of the isentropic rise (2.4) and reference of the viscosity law",
    ),
}


# ---------------------------------------------------------------- reference data set (CSV)


def reference_grid(pressures_bar=PRESSURES_BAR, temperatures_C=TEMPERATURES_C):
    """Evaluate :data:`REFERENCE` on the grid; dict of 1-D numpy columns (CSV units)."""
    P, TC = np.meshgrid(np.asarray(pressures_bar, float), np.asarray(temperatures_C, float),
                        indexing="ij")
    p, tc = P.ravel(), TC.ravel()
    pa, tk = p * 1e5, tc + T0_K
    return {
        "pressure_bar": p,
        "temperature_C": tc,
        "density_kg_m3": REFERENCE.density(pa, tk),
        "bulk_modulus_GPa": REFERENCE.bulk_modulus(pa, tk) / 1e9,
        "kinematic_viscosity_mm2_s": REFERENCE.kinematic_viscosity(pa, tk) * 1e6,
        "dynamic_viscosity_mPa_s": REFERENCE.dynamic_viscosity(pa, tk) * 1e3,
    }


def _csv_header_lines() -> list[str]:
    r = REFERENCE
    lines = [
        "ISO 4113 reference data set for cyclerail (generated; do not edit by hand).",
        "Regenerate: python -m cyclerail.fitting.fluid_fit  (function write_reference_csv).",
        "NOT measured data: a documented public correlation evaluated on a grid, with parameter",
        "values chosen inside the published ISO 4113 / diesel-fuel ranges (reasons below).",
        "Density: isothermal Murnaghan EOS (tangent bulk modulus linear in pressure):",
        "  K_T(p,T) = K0(T) + K1*(p - p_atm);  rho(p,T) = rho0(T)*(1 + K1*(p - p_atm)/K0(T))^(1/K1)",
        "  rho0(T) = rho15*(1 - alpha_v*(T - 15 C));  K0(T) = K0_40*exp(-b*(T - 40 C))",
        "Viscosity: Andrade/Vogel in T, Barus in p:",
        "  mu(p,T) = mu40*exp(B/(T-C) - B/(T40-C))*exp(alpha_p*(p - p_atm)), mu40 = nu40*rho(p_atm,40 C)",
        "  kinematic viscosity nu = mu/rho.  T in K inside the exponentials, p_atm = 101325 Pa.",
        f"Parameters: rho15 = {r.rho15_kg_m3} kg/m3, alpha_v = {r.alpha_v_per_K} 1/K, "
        f"K0_40 = {r.K0_40_Pa / 1e9} GPa, K1 = {r.K1}, b = {r.b_per_K} 1/K,",
        f"  nu40 = {r.nu40_mm2_s} mm2/s (mu40 = {r.mu40_Pa_s * 1e3:.6f} mPa s), "
        f"B = {r.vogel_B_K} K, C = {r.vogel_C_K} K, alpha_p = {r.alpha_p_per_Pa} 1/Pa.",
        "Reasons:",
    ]
    lines += [f"  {k}: {v}" for k, v in REFERENCE_REASONS.items()]
    lines.append("Columns: pressure absolute (bar), temperature (C), bulk modulus = isothermal tangent.")
    return ["# " + line for line in lines]


def write_reference_csv(path: str | Path) -> Path:
    """Write the reference data set (header comments + grid) to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = reference_grid()
    fmt = {
        "pressure_bar": "{:.1f}",
        "temperature_C": "{:.1f}",
        "density_kg_m3": "{:.6f}",
        "bulk_modulus_GPa": "{:.8f}",
        "kinematic_viscosity_mm2_s": "{:.8f}",
        "dynamic_viscosity_mPa_s": "{:.8f}",
    }
    with path.open("w", newline="") as fh:
        for line in _csv_header_lines():
            fh.write(line + "\n")
        fh.write(",".join(CSV_COLUMNS) + "\n")
        for i in range(len(cols["pressure_bar"])):
            fh.write(",".join(fmt[c].format(cols[c][i]) for c in CSV_COLUMNS) + "\n")
    return path


def read_reference_csv(path: str | Path = DATA_DIR / CSV_NAME) -> dict[str, np.ndarray]:
    """Read a reference CSV (``#`` comment lines skipped); dict of float columns."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


# ---------------------------------------------------------------- fit of (2.1)

_T_LO_K, _T_HI_K, _T_SCALE_K = 273.0, 420.0, 300.0


def _si_columns(data):
    p = jnp.asarray(data["pressure_bar"] * 1e5)
    T = jnp.asarray(data["temperature_C"] + T0_K)
    rho = jnp.asarray(data["density_kg_m3"])
    beta = jnp.asarray(data["bulk_modulus_GPa"] * 1e9)
    return p, T, rho, beta


def _nonlinear(phi):
    c_lo, c_hi = jnp.exp(phi[0]), jnp.exp(phi[1])
    a1 = (c_hi - c_lo) / (_T_HI_K - _T_LO_K)
    a2 = c_lo - a1 * _T_LO_K
    return a1, a2, phi[2], phi[3]


def _design(phi, p, T):
    a1, a2, a3, a5 = _nonlinear(phi)
    s = a3 + 1.0
    f = (p + a1 * T + a2) ** s / s
    A = jnp.stack([jnp.ones_like(T), p * (T / _T_SCALE_K) ** a5, p, jnp.sqrt(T)], axis=1)
    return f, A


def _linear_coefficients(phi, p, T, rho):
    f, A = _design(phi, p, T)
    scale = jnp.linalg.norm(A, axis=0)
    return jnp.linalg.lstsq(A / scale, rho - f)[0] / scale


def _coefficients_from_phi(phi, p, T, rho):
    a1, a2, a3, a5 = _nonlinear(phi)
    c = _linear_coefficients(phi, p, T, rho)
    return jnp.array([c[0], a1, a2, a3, c[1] * _T_SCALE_K ** (-a5), a5, c[2], c[3]])


def _fit_density_varpro(p, T, rho):
    def residual(phi, args):
        f, A = _design(phi, p, T)
        return f + A @ _linear_coefficients(phi, p, T, rho) - rho

    solver = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-12)

    @jax.jit
    def solve(phi0):
        sol = optx.least_squares(residual, solver, phi0, max_steps=500, throw=False)
        return sol.value, jnp.sqrt(jnp.mean(residual(sol.value, None) ** 2))

    # Starts: c(273 K) around K0/K1 ~ 1.4e8 Pa (the Murnaghan analogue of the offset), c falling
    # with T as K0 does; exponents over their plausible ranges.
    c_starts = np.log(np.array([0.3, 1.0, 3.0, 10.0]) * 1.4e8)
    best = None
    for lc, frac, a3, a5 in itertools.product(
        c_starts, (0.3, 0.6, 0.9), (-1.6, -1.2, -0.8, -0.4, -0.1), (-4.0, -1.0, 1.0, 4.0)
    ):
        phi, rms = solve(jnp.array([lc, lc + math.log(frac), a3, a5]))
        rms = float(rms)
        if math.isfinite(rms) and (best is None or rms < best[0]):
            best = (rms, phi)
    if best is None:
        raise RuntimeError("variable-projection fit of (2.1) failed from every start")
    return _coefficients_from_phi(best[1], p, T, rho)


_A5_MAX = 3.0  # |a5| bound of the polish (T^a5 stays a gentle power); the fit is insensitive to it


def _theta_from_a(a):
    c_lo = a[1] * _T_LO_K + a[2]
    c_hi = a[1] * _T_HI_K + a[2]
    a5 = jnp.clip(a[5], -0.999 * _A5_MAX, 0.999 * _A5_MAX)
    return jnp.array([a[0], jnp.log(c_lo), jnp.log(c_hi), a[3], a[4] * _T_SCALE_K ** a[5],
                      jnp.arctanh(a5 / _A5_MAX), a[6], a[7]])


def _a_from_theta(th):
    a1, a2, a3, _ = _nonlinear(jnp.array([th[1], th[2], th[3], 0.0]))
    a5 = _A5_MAX * jnp.tanh(th[5])
    return jnp.array([th[0], a1, a2, a3, th[4] * _T_SCALE_K ** (-a5), a5, th[6], th[7]])


def _polish(a_start, p, T, rho, beta, bulk_weight):
    """LM on all eight coefficients, reparametrised: c(273 K), c(420 K) > 0 by logs (base of the
    power positive on the envelope), a4 scaled by 300 K^a5, |a5| < _A5_MAX by tanh."""
    th0 = _theta_from_a(a_start)
    scale = jnp.where(jnp.abs(th0) > 0, jnp.abs(th0), 1.0)

    def residual(x, args):
        a = _a_from_theta(x * scale)
        r_rho, drho = jax.jvp(lambda q: kolade_density(q, T, a), (p,), (jnp.ones_like(p),))
        r = [r_rho - rho]
        if bulk_weight > 0:
            r.append(bulk_weight * (r_rho / drho / beta - 1.0))
        return jnp.concatenate(r)

    solver = optx.LevenbergMarquardt(rtol=1e-13, atol=1e-13)
    sol = optx.least_squares(residual, solver, th0 / scale, max_steps=5000, throw=False)
    return _a_from_theta(sol.value * scale)


def fit_statistics(a, data) -> dict[str, float]:
    """Residuals of the coefficients ``a`` (SI convention) against a reference data dict."""
    p, T, rho, beta = _si_columns(data)
    a = jnp.asarray(a)
    rho_fit, drho = jax.jvp(lambda q: kolade_density(q, T, a), (p,), (jnp.ones_like(p),))
    r = np.asarray(rho_fit - rho)
    rel = r / np.asarray(rho)
    kerr = np.asarray(rho_fit / drho / beta - 1.0)
    i_r, i_k = int(np.argmax(np.abs(r))), int(np.argmax(np.abs(kerr)))
    pb, tc = data["pressure_bar"], data["temperature_C"]
    return {
        "n_points": float(r.size),
        "density_rms_kg_m3": float(np.sqrt(np.mean(r**2))),
        "density_max_kg_m3": float(np.abs(r).max()),
        "density_max_at_bar": float(pb[i_r]),
        "density_max_at_C": float(tc[i_r]),
        "density_rms_rel": float(np.sqrt(np.mean(rel**2))),
        "density_max_rel": float(np.abs(rel).max()),
        "bulk_modulus_rms_rel": float(np.sqrt(np.mean(kerr**2))),
        "bulk_modulus_max_rel": float(np.abs(kerr).max()),
        "bulk_modulus_max_at_bar": float(pb[i_k]),
        "bulk_modulus_max_at_C": float(tc[i_k]),
    }


def envelope_check(a) -> dict[str, float]:
    """Checks of the fitted (2.1) on the extended envelope 0-4000 bar, 273-420 K.

    Returns the minimum of the power base ``p + a1 T + a2`` (Pa), and min/max of the bulk
    modulus (Pa) — the base must stay ≫ the guard width and β > 0 everywhere.
    """
    P, T = np.meshgrid(np.linspace(0.0, 4000e5, 81), np.linspace(273.0, 420.0, 30), indexing="ij")
    P, T = jnp.asarray(P.ravel()), jnp.asarray(T.ravel())
    a = jnp.asarray(a)
    base = P + a[1] * T + a[2]
    rho, drho = jax.jvp(lambda q: kolade_density(q, T, a), (P,), (jnp.ones_like(P),))
    beta = rho / drho
    return {
        "base_min_Pa": float(jnp.min(base)),
        "bulk_modulus_min_Pa": float(jnp.min(beta)),
        "bulk_modulus_max_Pa": float(jnp.max(beta)),
        "drho_dp_min": float(jnp.min(drho)),
    }


@dataclasses.dataclass
class FitResult:
    a: np.ndarray  # a0..a7, SI convention of kolade_density
    stats: dict[str, float]  # final fit
    stats_density_only: dict[str, float]  # step 1 (density-only variable projection)
    envelope: dict[str, float]
    bulk_weight: float


def fit_kolade(data: dict[str, np.ndarray], bulk_weight: float = 30.0) -> FitResult:
    """Fit a0..a7 of thesis (2.1) to a reference data dict (see module docstring)."""
    p, T, rho, beta = _si_columns(data)
    a_dens = _fit_density_varpro(p, T, rho)
    a = _polish(a_dens, p, T, rho, beta, bulk_weight)
    env = envelope_check(a)
    if not (env["base_min_Pa"] > 40 * KOLADE_BASE_WIDTH_PA and env["drho_dp_min"] > 0):
        raise RuntimeError(f"fitted (2.1) leaves the physical envelope: {env}")
    return FitResult(
        a=np.asarray(a),
        stats=fit_statistics(a, data),
        stats_density_only=fit_statistics(a_dens, data),
        envelope=env,
        bulk_weight=bulk_weight,
    )


# ---------------------------------------------------------------- TOML output


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_num(x: float) -> str:
    return repr(float(x))


def write_fluid_toml(path: str | Path, fit: FitResult, csv_name: str = CSV_NAME) -> Path:
    """Write ``fluid_iso4113.toml``: fitted a0..a7 with provenance and the other coefficients."""
    path = Path(path)
    r, s = REFERENCE, fit.stats
    today = datetime.date.today().isoformat()
    kolade_source = (
        f"fit by fitting/fluid_fit.py to cyclerail/data/{csv_name} ({int(s['n_points'])} points, "
        f"1-3000 bar x 20-120 C), Levenberg-Marquardt (optimistix, float64), bulk weight "
        f"{fit.bulk_weight:g} kg/m3: density RMS {s['density_rms_kg_m3']:.3f} kg/m3 "
        f"(max {s['density_max_kg_m3']:.3f}), bulk modulus RMS {100 * s['bulk_modulus_rms_rel']:.2f} % "
        f"(max {100 * s['bulk_modulus_max_rel']:.2f} %), {today}"
    )
    mu_ref_mPa_s = r.mu40_Pa_s * 1e3
    lines = [
        "# Fluid properties of the ISO 4113 test fluid for cyclerail (thesis section 2.2).",
        "# Generated by `python -m cyclerail.fitting.fluid_fit`; edit that script, not this file.",
        "#",
        "# README",
        "# Each value is a number or { value = ..., source = \"...\" }; the key suffix is the unit;",
        "# cyclerail.fluid.load_fluid converts to SI once. Unknown keys are an error.",
        "# kolade_a: a0..a7 of thesis (2.1), evaluated in plain SI: p in Pa (absolute), T in K,",
        "#   rho in kg/m3, i.e. rho = a0 + (p + a1 T + a2)^(a3+1)/(a3+1) + p (a4 T^a5 + a6) + a7 sqrt(T).",
        "#   They are fitted to cyclerail/data/iso4113_reference.csv, a reference data set generated",
        "#   from a documented public correlation (Murnaghan EOS with rho15 = "
        f"{r.rho15_kg_m3} kg/m3,",
        f"#   alpha_v = {r.alpha_v_per_K} 1/K, K0(40 C) = {r.K0_40_Pa / 1e9} GPa, dK/dp = {r.K1}, "
        f"dlnK0/dT = -{r.b_per_K} 1/K;",
        "#   reasons in the CSV header) because the measured data of the thesis (ref. [3]) are not",
        "#   public. The bulk modulus (2.2) is the autodiff derivative of (2.1), not a separate fit.",
        f"#   Density-only fit reached RMS {fit.stats_density_only['density_rms_kg_m3']:.3f} kg/m3 "
        f"with bulk-modulus max error {100 * fit.stats_density_only['bulk_modulus_max_rel']:.2f} %;",
        "#   the joint fit below trades a little density RMS for a flatter bulk-modulus error.",
        f"#   Largest bulk-modulus error at {s['bulk_modulus_max_at_bar']:g} bar, "
        f"{s['bulk_modulus_max_at_C']:g} C. On 0-4000 bar, 273-420 K: power base >= "
        f"{fit.envelope['base_min_Pa']:.3g} Pa,",
        f"#   bulk modulus {fit.envelope['bulk_modulus_min_Pa'] / 1e9:.3f}-"
        f"{fit.envelope['bulk_modulus_max_Pa'] / 1e9:.3f} GPa.",
        "# viscosity_*: mu = mu_ref exp(B/(T-C) - B/(T_ref-C)) exp(alpha (p - p_ref)), the same",
        "#   correlation that generated the CSV (no fit needed), p_ref = reference_pressure_bar.",
        "# vapor_*, isentropic_*, molar_mass_*: representative magnitudes, see each source.",
        "",
        "kolade_a = { value = [" + ", ".join(_toml_num(x) for x in fit.a) + "], source = "
        + _toml_str(kolade_source) + " }",
        "",
        "viscosity_ref_mPa_s = { value = " + _toml_num(mu_ref_mPa_s) + ", source = "
        + _toml_str(
            f"ISO 4113 kinematic viscosity 2.45-2.75 mm2/s at 40 C; {r.nu40_mm2_s} mm2/s x "
            f"rho(1 atm, 40 C) = {float(r.density(P_ATM_PA, 40.0 + T0_K)):.3f} kg/m3"
        ) + " }",
        "viscosity_T_ref_C = { value = 40.0, source = \"ISO 4113 viscosity specification temperature\" }",
        "viscosity_vogel_B_K = { value = " + _toml_num(r.vogel_B_K) + ", source = "
        + _toml_str(REFERENCE_REASONS["vogel_B_K"]) + " }",
        "viscosity_vogel_C_K = { value = " + _toml_num(r.vogel_C_K) + ", source = "
        + _toml_str(REFERENCE_REASONS["vogel_C_K"]) + " }",
        "viscosity_barus_alpha_1_per_GPa = { value = " + _toml_num(r.alpha_p_per_Pa * 1e9)
        + ", source = " + _toml_str(REFERENCE_REASONS["alpha_p_per_Pa"]) + " }",
        "",
    ]
    for key, (value, source) in REPRESENTATIVE.items():
        lines.append(f"{key} = {{ value = {_toml_num(value)}, source = {_toml_str(source)} }}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def format_report(fit: FitResult) -> str:
    """Human-readable fit summary."""
    out = [f"a0..a7 (SI: p Pa, T K, rho kg/m3): {np.array2string(fit.a, precision=10)}"]
    for label, s in (("density-only fit", fit.stats_density_only),
                     (f"final fit (bulk weight {fit.bulk_weight:g})", fit.stats)):
        out.append(
            f"{label}: density RMS {s['density_rms_kg_m3']:.4f} kg/m3 "
            f"({100 * s['density_rms_rel']:.4f} %), max {s['density_max_kg_m3']:.4f} kg/m3 "
            f"({100 * s['density_max_rel']:.4f} %) at {s['density_max_at_bar']:g} bar "
            f"{s['density_max_at_C']:g} C; bulk modulus RMS {100 * s['bulk_modulus_rms_rel']:.3f} %, "
            f"max {100 * s['bulk_modulus_max_rel']:.3f} % at {s['bulk_modulus_max_at_bar']:g} bar "
            f"{s['bulk_modulus_max_at_C']:g} C"
        )
    e = fit.envelope
    out.append(
        f"envelope 0-4000 bar, 273-420 K: base >= {e['base_min_Pa']:.4g} Pa, bulk modulus "
        f"{e['bulk_modulus_min_Pa'] / 1e9:.4f}-{e['bulk_modulus_max_Pa'] / 1e9:.4f} GPa"
    )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m cyclerail.fitting.fluid_fit",
        description="Regenerate the ISO 4113 reference CSV and fit the Kolade EOS (thesis (2.1)).",
    )
    parser.add_argument("--out", type=Path, default=DATA_DIR,
                        help=f"output folder for {CSV_NAME} and {TOML_NAME} (default: {DATA_DIR})")
    parser.add_argument("--bulk-weight", type=float, default=30.0,
                        help="weight (kg/m3) of the relative bulk-modulus residual; 0 = density only")
    args = parser.parse_args(argv)
    csv_path = write_reference_csv(args.out / CSV_NAME)
    fit = fit_kolade(read_reference_csv(csv_path), bulk_weight=args.bulk_weight)
    toml_path = write_fluid_toml(args.out / TOML_NAME, fit)
    print(format_report(fit))
    print(f"wrote {csv_path}\nwrote {toml_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
