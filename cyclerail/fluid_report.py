"""Tables and plots of the fluid properties of a :class:`cyclerail.fluid.Fluid`.

``fluid_report(fluid, out_dir)`` writes ``fluid_properties.csv`` (a p × T grid of density,
isothermal bulk modulus, viscosities, vapor pressure, isentropic temperature rise and the
isentropic bulk modulus) and ``fluid_properties.png`` (2×2 panels vs pressure, one curve per
temperature); ``fluid_table`` returns the same grid as printable text.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from cyclerail.fluid import Fluid

DEFAULT_PRESSURES_BAR = (1.0, 100.0, 250.0, 500.0, 1000.0, 1500.0, 2000.0, 2500.0, 3000.0)
DEFAULT_TEMPERATURES_C = (20.0, 40.0, 60.0, 80.0, 100.0, 120.0)

# (column, header of the text table, format)
_COLUMNS = (
    ("pressure_bar", "p [bar]", "{:8.1f}"),
    ("temperature_C", "T [C]", "{:6.1f}"),
    ("density_kg_m3", "rho [kg/m3]", "{:11.3f}"),
    ("bulk_modulus_GPa", "beta [GPa]", "{:10.4f}"),
    ("dynamic_viscosity_mPa_s", "mu [mPa s]", "{:10.4f}"),
    ("kinematic_viscosity_mm2_s", "nu [mm2/s]", "{:10.4f}"),
    ("vapor_pressure_Pa", "p_v [Pa]", "{:9.1f}"),
    ("isentropic_temperature_rise_K", "dT_s [K]", "{:8.3f}"),
    ("isentropic_bulk_modulus_GPa", "beta_s [GPa]", "{:12.4f}"),
)


def _grid(fluid: Fluid, pressures_bar, temperatures_C) -> dict[str, np.ndarray]:
    pb = np.asarray(pressures_bar, dtype=float)
    tc = np.asarray(temperatures_C, dtype=float)
    P, TC = np.meshgrid(pb, tc, indexing="ij")
    p, T = P.ravel() * 1e5, TC.ravel() + 273.15

    @jax.jit
    def props(fl, p, T):
        return {
            "density_kg_m3": fl.density(p, T),
            "bulk_modulus_GPa": fl.bulk_modulus(p, T) / 1e9,
            "dynamic_viscosity_mPa_s": fl.viscosity(p, T) * 1e3,
            "kinematic_viscosity_mm2_s": fl.kinematic_viscosity(p, T) * 1e6,
            "vapor_pressure_Pa": fl.vapor_pressure(T),
            "isentropic_temperature_rise_K": fl.temperature_rise(p) + 0.0 * T,
            "isentropic_bulk_modulus_GPa": fl.compressed_bulk_modulus(p, T) / 1e9,
        }

    out = {"pressure_bar": P.ravel(), "temperature_C": TC.ravel()}
    out.update({k: np.asarray(v) for k, v in props(fluid, p, T).items()})
    return out


def fluid_table(fluid: Fluid, pressures_bar=DEFAULT_PRESSURES_BAR,
                temperatures_C=DEFAULT_TEMPERATURES_C) -> str:
    """Printable text table of the fluid properties on a pressure × temperature grid.

    ``beta`` is the isothermal bulk modulus (2.2); ``dT_s`` the isentropic temperature rise (2.4)
    from the reference pressure; ``beta_s`` the bulk modulus along that isentrope starting at T.
    """
    g = _grid(fluid, pressures_bar, temperatures_C)
    widths = [len(fmt.format(0.0)) for _, _, fmt in _COLUMNS]
    head = "  ".join(h.rjust(w) for (_, h, _), w in zip(_COLUMNS, widths))
    lines = [head, "-" * len(head)]
    for i in range(len(g["pressure_bar"])):
        lines.append("  ".join(fmt.format(g[c][i]).rjust(w)
                               for (c, _, fmt), w in zip(_COLUMNS, widths)))
    return "\n".join(lines)


def fluid_report(fluid: Fluid, out_dir, pressures_bar=None, temperatures_C=None) -> list[Path]:
    """Write ``fluid_properties.csv`` and ``fluid_properties.png`` to ``out_dir``; returns paths.

    Defaults: the CSV uses :data:`DEFAULT_PRESSURES_BAR` × :data:`DEFAULT_TEMPERATURES_C`; the
    plot uses 1-3000 bar (61 points) and the same temperatures.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pressures = DEFAULT_PRESSURES_BAR if pressures_bar is None else pressures_bar
    temps = DEFAULT_TEMPERATURES_C if temperatures_C is None else temperatures_C

    g = _grid(fluid, pressures, temps)
    csv_path = out_dir / "fluid_properties.csv"
    with csv_path.open("w", newline="") as fh:
        fh.write(",".join(c for c, _, _ in _COLUMNS) + "\n")
        for i in range(len(g["pressure_bar"])):
            fh.write(",".join(repr(float(g[c][i])) for c, _, _ in _COLUMNS) + "\n")

    p_plot = np.linspace(1.0, 3000.0, 61) if pressures_bar is None else np.asarray(pressures, float)
    gp = _grid(fluid, p_plot, temps)
    n_p = len(p_plot)
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True)
    gp["final_temperature_C"] = gp["temperature_C"] + gp["isentropic_temperature_rise_K"]
    panels = (
        (axes[0, 0], "density_kg_m3", "density ρ [kg/m³]  (2.1)"),
        (axes[0, 1], "bulk_modulus_GPa", "isothermal bulk modulus β [GPa]  (2.2)"),
        (axes[1, 0], "dynamic_viscosity_mPa_s", "dynamic viscosity μ [mPa·s]"),
        (axes[1, 1], "final_temperature_C", "T after isentropic compression from 1 atm [°C]  (2.4)"),
    )
    for k, tc in enumerate(np.asarray(temps, float)):
        idx = np.arange(n_p) * len(temps) + k  # grid is pressure-major
        pv = float(gp["vapor_pressure_Pa"][idx[0]])
        for ax, col, _ in panels:
            label = f"{tc:g} °C (p_v {pv:.0f} Pa)" if col == "final_temperature_C" else f"{tc:g} °C"
            ax.plot(gp["pressure_bar"][idx], gp[col][idx], label=label)
    for ax, _, title in panels:
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
    axes[1, 0].set_yscale("log")
    for ax in axes[1]:
        ax.set_xlabel("pressure [bar]")
    axes[0, 0].legend(fontsize=8)
    axes[1, 1].legend(fontsize=8, loc="upper left")
    fig.suptitle("cyclerail fluid properties")
    fig.tight_layout()
    png_path = out_dir / "fluid_properties.png"
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return [csv_path, png_path]
