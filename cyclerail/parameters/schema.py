"""The one schema of a cyclerail parameter set: sections, keys, units, allowed ranges, meaning.

Everything else (TOML loading, validation, the SI pytree classes, ``params show``) is derived
from :data:`SCHEMA`, so a parameter is declared exactly once.

A numeric field is ``Field(name, unit, lo, hi, doc, shape)``: the TOML key is ``f"{name}_{unit}"``
(``unit == "1"`` means dimensionless and the key is just ``name``), the allowed range
``[lo, hi]`` is in the file's unit, and ``shape`` is ``()`` for scalars or ``"table"`` for a
1-D list. Structural choices (number of plungers, firing order, ...) live in the ``structure``
section as :class:`Static` fields: they become static pytree fields (changing them recompiles).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Field:
    name: str
    unit: str
    lo: float
    hi: float
    doc: str
    shape: object = ()  # () scalar, "table" 1-D list

    @property
    def key(self) -> str:
        return self.name if self.unit == "1" else f"{self.name}_{self.unit}"


@dataclass(frozen=True)
class Static:
    name: str
    kind: type  # int, str, bool, tuple
    doc: str
    choices: tuple = ()
    lo: int | None = None
    hi: int | None = None

    @property
    def key(self) -> str:
        return self.name


F = Field

SCHEMA: dict[str, tuple] = {
    "structure": (
        Static("n_plungers", int, "number of HPP plungers (pumping chambers)", lo=1, hi=6),
        Static("lobes_per_plunger", int, "cam lobes per plunger (pump at crank speed)", lo=1, hi=4),
        Static("n_cylinders", int, "engine cylinders (four-stroke)", lo=1, hi=16),
        Static("firing_order", tuple, "cylinder numbers in firing order (1-based)"),
        Static("active_cylinders", tuple, "cylinders whose injector is connected and fired"),
        Static("cam_law", str, "plunger lift law", choices=("harmonic", "table")),
        Static("fluid", str, "fluid data set: cyclerail/data/fluid_<name>.toml or a path"),
        Static("hpv_enabled", bool, "rail high-pressure valve present (paper (9)-(14))"),
        Static("mdv_enabled", bool, "mechanical dump valve present (thesis 1.1.1)"),
    ),
    "environment": (
        F("tank_pressure", "bar", 0.5, 2.0, "tank / return line pressure (absolute)"),
        F("cambox_pressure", "bar", 0.5, 5.0, "pressure under the plunger (cam box, absolute)"),
        F("cylinder_pressure", "bar", 0.5, 200.0, "pressure the nozzles inject into"),
    ),
    "lpp": (
        F("displacement", "cm3_per_rev", 0.1, 50.0, "gear pump displacement, thesis (2.7)"),
        F("speed_ratio", "1", 0.1, 5.0, "LPP speed / crank speed"),
        F("gear_clearance", "um", 0.0, 100.0, "Poiseuille leak clearance, thesis (2.8)"),
        F("constant_leak", "g_per_s", 0.0, 50.0, "constant internal back-flow term, thesis 2.5.1"),
        F("filter_effective_area", "mm2", 0.1, 1000.0,
          "Cd*A of the suction filter (cross-coupling restriction, thesis 2.5)"),
    ),
    "relief": (
        F("inlet_area", "mm2", 0.1, 500.0, "area A1 loaded by the LPP outlet pressure, thesis (2.9)"),
        F("outlet_area", "mm2", 0.0, 500.0, "area A2 loaded by the LPP inlet pressure, thesis (2.9)"),
        F("preload", "N", 0.0, 500.0, "spring pretension, thesis (2.9)"),
        F("spring_rate", "N_per_mm", 0.01, 1000.0, "spring rate k, thesis (2.9)"),
        F("lift_max", "mm", 0.01, 20.0, "maximum lift"),
        F("seat_diameter", "mm", 0.1, 30.0, "seat diameter (curtain area pi*d*lift)"),
        F("cd", "1", 0.05, 1.0, "discharge coefficient"),
    ),
    "lp_volumes": (
        F("before_imv_volume", "cm3", 0.1, 5000.0, "LPP outlet, filter and lines up to the IMV"),
        F("after_imv_volume", "cm3", 0.1, 1000.0, "gallery between IMV and the ICVs"),
    ),
    "air_bleed": (
        F("diameter", "mm", 0.0, 5.0, "air-bleed orifice to tank (thesis 2.5)"),
        F("cd", "1", 0.05, 1.0, "discharge coefficient (thesis 2.5: about 0.6)"),
    ),
    "venturi": (
        F("diameter", "mm", 0.0, 5.0, "venturi restriction from after-IMV gallery to tank (thesis 2.5)"),
        F("cd", "1", 0.05, 1.0, "discharge coefficient (thesis 2.5: about 0.6)"),
    ),
    "imv": (
        F("table_current", "A", 0.0, 5.0, "IMV curve: currents (strictly increasing)", "table"),
        F("table_effective_area", "mm2", 0.0, 100.0,
          "IMV curve: effective flow area Cd*A at those currents (non-increasing), thesis Fig 2.3",
          "table"),
        F("max_effective_area", "mm2", 0.01, 100.0,
          "effective area of the fully open IMV (= 100 % IMV area, thesis App. D)"),
        F("resistance", "ohm", 0.1, 100.0, "coil resistance, paper (3)"),
        F("inductance", "mH", 0.01, 1000.0, "coil inductance, paper (3)"),
        F("spool_mass", "g", 0.1, 500.0, "moving mass of the spool m_imv, paper (5) (control.py spool actuator)"),
        F("spool_spring_rate", "N_per_mm", 0.01, 1000.0, "sum of both spring stiffnesses K_imv, paper (5)"),
        F("spool_damping", "N_s_per_m", 0.0, 1e4, "viscous damping nu_imv of the spool, paper (5)"),
        F("force_constant", "N_per_A", 0.01, 500.0, "K_eimv, electromagnetic force per ampere, paper (4)"),
    ),
    "hpp": (
        F("plunger_diameter", "mm", 3.0, 20.0, "plunger diameter"),
        F("stroke", "mm", 1.0, 30.0, "plunger stroke (thesis App. C: 13 mm)"),
        F("dead_volume", "cm3", 0.01, 10.0, "chamber volume at TDC (compression volume V_c, (2.31))"),
        F("plunger_mass", "g", 1.0, 1000.0, "moving mass of one floating plunger"),
        F("cam_contact_stiffness", "N_per_um", 1.0, 1e4, "max cam/plunger contact stiffness, (2.12)"),
        F("cam_contact_penetration", "um", 0.1, 200.0, "penetration of full contact stiffness, (2.12)"),
        F("cam_contact_damping_ratio", "1", 0.0, 2.0, "contact damping / critical damping"),
        F("phase", "deg", -360.0, 360.0, "crank angle of plunger 1 top dead centre"),
        F("cam_table_angle", "deg", 0.0, 360.0, "tabulated lift law: cam angle over one lobe", "table"),
        F("cam_table_lift", "mm", 0.0, 30.0, "tabulated lift law: lift (used if cam_law = table)", "table"),
    ),
    "leakage": (
        F("clearance", "um", 0.1, 20.0, "nominal radial plunger clearance at the reference temperature"),
        F("length_min", "mm", 1.0, 100.0, "leakage length at BDC, thesis (2.34)"),
        F("length_max", "mm", 1.0, 100.0, "maximum leakage length, thesis (2.34)"),
        F("barrel_outer_radius", "mm", 3.0, 50.0, "barrel outer radius R_cyl,o, thesis (2.35)"),
        F("barrel_youngs_modulus", "GPa", 50.0, 500.0, "barrel E, thesis (2.35)"),
        F("barrel_poisson_ratio", "1", 0.1, 0.49, "barrel nu, thesis (2.35)"),
        F("barrel_expansion", "per_K", 0.0, 5e-5, "barrel thermal expansion, thesis (2.37)"),
        F("plunger_youngs_modulus", "GPa", 50.0, 500.0, "plunger E, thesis (2.35)"),
        F("plunger_poisson_ratio", "1", 0.1, 0.49, "plunger nu, thesis (2.35)"),
        F("plunger_expansion", "per_K", 0.0, 5e-5, "plunger thermal expansion, thesis (2.37)"),
        F("reference_temperature", "C", -30.0, 150.0, "temperature of the nominal clearance"),
    ),
    "icv": (
        F("bore_diameter", "mm", 0.5, 30.0, "D_bore, thesis (2.11), (2.13)"),
        F("rod_diameter", "mm", 0.0, 20.0, "D_rod, thesis (2.11), (2.13)"),
        F("lift_max", "mm", 0.01, 5.0, "lift at the stop"),
        F("mass", "g", 0.01, 100.0, "moving mass, thesis (2.10)"),
        F("spring_rate", "N_per_mm", 0.01, 1000.0, "spring rate"),
        F("preload", "N", 0.0, 500.0, "spring force at zero lift"),
        F("cd_max", "1", 0.05, 1.0, "maximum discharge coefficient, thesis (2.14)"),
        F("lambda_crit", "1", 1.0, 1e5, "critical flow number, thesis (2.14)"),
        F("contact_stiffness", "N_per_um", 0.01, 1e4, "seat/stop max contact stiffness, (2.12)"),
        F("contact_penetration", "um", 0.1, 100.0, "penetration of full stiffness, (2.12)"),
        F("contact_damping_ratio", "1", 0.0, 2.0, "contact damping / critical damping"),
    ),
    "ocv": (
        F("bore_diameter", "mm", 0.5, 30.0, "D_bore (seat bore), thesis (2.18)-(2.22)"),
        F("cone_diameter", "mm", 0.5, 30.0, "D_cone, thesis (2.22)-(2.27)"),
        F("poppet_diameter", "mm", 0.5, 30.0, "D_poppet, thesis (2.27), (2.29)"),
        F("alpha", "deg", 5.0, 85.0, "lower poppet cone half angle alpha, thesis (2.19)-(2.22) (h = lift sin(alpha) + S0)"),
        F("sigma", "deg", 5.0, 85.0, "seat cone half angle sigma, thesis (2.22)-(2.25) (A2 at D_cone: lift sin(sigma))"),
        F("lift_max", "mm", 0.01, 5.0, "lift at the stop"),
        F("lift_set", "mm", 0.001, 5.0, "lift at which full seat pressure force acts, (2.28)"),
        F("mass", "g", 0.01, 100.0, "moving mass"),
        F("spring_rate", "N_per_mm", 0.01, 1000.0, "spring rate"),
        F("preload", "N", 0.0, 500.0, "spring force at zero lift"),
        F("cd_max", "1", 0.05, 1.0, "maximum discharge coefficient, thesis (2.14)"),
        F("lambda_crit", "1", 1.0, 1e5, "critical flow number, thesis (2.14)"),
        F("contact_stiffness", "N_per_um", 0.01, 1e4, "seat/stop max contact stiffness, (2.12)"),
        F("contact_penetration", "um", 0.1, 100.0, "penetration of full stiffness, (2.12)"),
        F("contact_damping_ratio", "1", 0.0, 2.0, "contact damping / critical damping"),
    ),
    "line": (
        F("volume", "cm3", 0.01, 1000.0, "HPP outlet gallery and fuel line to the rail"),
    ),
    "orifice": (
        F("diameter", "mm", 0.1, 10.0, "restriction between fuel line and rail, thesis 2.7"),
        F("cd", "1", 0.05, 1.0, "discharge coefficient"),
    ),
    "rail": (
        F("volume", "cm3", 1.0, 1000.0, "rail (and injector pipes) volume"),
        F("volume_factor", "1", 0.1, 20.0, "multiplier on the rail volume (thesis 3.4 needed 5)"),
    ),
    "injector": (
        F("nozzle_effective_area", "mm2", 0.001, 10.0, "Cd*A of all nozzle holes of one injector"),
        F("start_of_injection", "deg", -60.0, 60.0, "command start, crank degrees before TDC"),
        F("delay_open", "ms", 0.0, 5.0, "hydraulic delay from command start to needle motion"),
        F("ramp_open", "ms", 0.001, 5.0, "needle opening time (0 to full lift)"),
        F("delay_close", "ms", 0.0, 5.0, "delay from command end to needle closing motion"),
        F("ramp_close", "ms", 0.001, 5.0, "needle closing time (full lift to 0)"),
        F("pilot_effective_area", "mm2", 0.0, 1.0, "Cd*A of the pilot (control) valve path"),
        F("pilot_close_delay", "ms", 0.0, 5.0, "pilot valve stays open this long after command end"),
        F("pilot_ramp", "ms", 0.001, 5.0, "pilot valve opening/closing time"),
        F("static_leakage_coefficient", "mg_per_s_per_bar", 0.0, 10.0,
          "laminar static leakage of one injector per bar of rail pressure"),
    ),
    "mdv": (
        F("trigger_pressure", "bar", 500.0, 5000.0, "rail pressure that triggers the MDV (thesis 1.1.1)"),
        F("limp_home_pressure", "bar", 100.0, 3000.0, "pressure the triggered MDV controls to"),
        F("max_area", "mm2", 0.01, 50.0, "flow area of the fully open MDV"),
        F("regulation_band", "bar", 1.0, 1000.0, "pressure rise over limp-home for full opening"),
        F("cd", "1", 0.05, 1.0, "discharge coefficient"),
    ),
    "hpv": (
        F("ball_diameter", "mm", 0.5, 20.0, "ball diameter d_b, paper (10)"),
        F("seat_semi_angle", "deg", 5.0, 85.0, "conical seat semi-angle theta, paper (10), (14)"),
        F("active_area", "mm2", 0.01, 100.0, "area S_a loaded by rail pressure, paper (13)"),
        F("mass", "g", 0.01, 100.0, "moving mass, paper (11)"),
        F("spring_rate", "N_per_mm", 0.01, 1000.0, "spring rate, paper (11)"),
        F("preload", "N", 0.0, 1000.0, "spring force at zero lift"),
        F("friction", "N_s_per_m", 0.0, 1e4, "viscous friction, paper (11)"),
        F("force_constant", "N_per_A", 0.0, 500.0, "K_ehpv, paper (12) (paper tuned 35, then 60)"),
        F("resistance", "ohm", 0.1, 100.0, "coil resistance, paper (12)"),
        F("inductance", "mH", 0.01, 1000.0, "coil inductance, paper (12)"),
        F("cq", "1", 0.05, 1.0, "flow coefficient, paper (9)"),
        F("seat_contact_stiffness", "N_per_um", 0.01, 1e4, "ball/seat max contact stiffness, (2.12)"),
        F("seat_contact_penetration", "um", 0.1, 100.0, "penetration of full seat stiffness, (2.12)"),
    ),
}


def section_fields(section: str) -> tuple:
    return SCHEMA[section]


def all_keys() -> list[str]:
    """Every valid ``section.key`` of a parameter file."""
    return [f"{sec}.{f.key}" for sec, fields in SCHEMA.items() for f in fields]
