"""Write the JSBSim definition of ``small-uav`` (sim_vehicle/dynamics/aircraft_data/).

The aircraft is the Aerosonde UAV as published by R. W. Beard and T. W.
McLain, *Small Unmanned Aircraft: Theory and Practice*, Princeton University
Press, 2012: mass, inertia, geometry and every aerodynamic coefficient from
Appendix E (Table E.2, "Aerosonde"), with the nonlinear lift and drag of
chapter 4 (eq 4.9-4.11: the blended flat-plate lift with M and alpha0, and the
quadratic drag polar with C_D_p and Oswald factor e). The book's propulsion is
a thrust law, not a motor, so the propeller is the 20 in propeller of the same
authors' revised propulsion model (the book's supplement: C_T(J) and C_Q(J)
quadratics, D = 0.508 m), driven by a JSBSim electric motor whose power is a
choice of this model (``MOTOR_POWER_W``, see below).

Two signs in Table E.2 are inconsistent with a conventional tail (C_L_delta_e
< 0 with C_m_delta_e < 0; C_Y_delta_r < 0 with C_n_delta_r < 0 and
C_ell_delta_r > 0); they are kept as printed, since they are the published
plant (their effect is small: a few percent of the lift and side force).

The lift and drag curves are tabulated from the book's formulas (JSBSim
interpolates linearly between the points); every other term is a product of
a coefficient and its variable, as in the book (eq 4.14-4.16). Rerun after a
change: ``python tools/make_small_uav.py`` (the files are committed).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent / "sim_vehicle" / "dynamics" / "aircraft_data"

# Beard & McLain (2012), Appendix E, Table E.2 (Aerosonde).
MASS_KG = 13.5
JX, JY, JZ, JXZ = 0.8244, 1.135, 1.759, 0.1204  # kg m^2
S_M2, B_M, C_M = 0.55, 2.8956, 0.18994
E_OSWALD = 0.9
C_L_0, C_L_ALPHA, C_L_Q, C_L_DELTA_E = 0.28, 3.45, 0.0, -0.36
C_D_P = 0.0437
C_M_0, C_M_ALPHA, C_M_Q, C_M_DELTA_E = -0.02338, -0.38, -3.6, -0.5
BLEND_M, ALPHA0_RAD = 50.0, 0.4712
C_Y_0, C_Y_BETA, C_Y_P, C_Y_R, C_Y_DELTA_A, C_Y_DELTA_R = 0.0, -0.98, 0.0, 0.0, 0.0, -0.17
C_ELL_0, C_ELL_BETA, C_ELL_P, C_ELL_R = 0.0, -0.12, -0.26, 0.14
C_ELL_DELTA_A, C_ELL_DELTA_R = 0.08, 0.105
C_N_0, C_N_BETA, C_N_P, C_N_R = 0.0, 0.25, 0.022, -0.35
C_N_DELTA_A, C_N_DELTA_R = 0.06, -0.032

# Propeller of the authors' revised propulsion model (book supplement).
PROP_DIAMETER_M = 0.508
C_T = (0.09357, -0.06044, -0.1079)  # C_T(J) = C_T0 + C_T1 J + C_T2 J^2
C_Q = (0.005230, 0.004970, -0.01664)  # C_Q(J); C_P = 2 pi C_Q
PROP_IXX_KGM2 = 0.002
"""Rotor inertia (propeller and motor): a choice (a 20 in propeller is about 0.0013)."""
MOTOR_POWER_W = 1200.0
"""Maximum shaft power: a choice, giving a top level speed of about 37 m/s."""

SURFACE_RANGE_DEG = 45.0
"""Mechanical range of elevator, ailerons and rudder: norm command +/-1 is +/-45 deg."""


def blended_lift(alpha: float) -> float:
    """Beard & McLain eq 4.9: linear lift blended into a flat plate past alpha0 (sigma, eq 4.10)."""
    m, a0 = BLEND_M, ALPHA0_RAD
    num = 1.0 + math.exp(-m * (alpha - a0)) + math.exp(m * (alpha + a0))
    den = (1.0 + math.exp(-m * (alpha - a0))) * (1.0 + math.exp(m * (alpha + a0)))
    sigma = num / den
    linear = C_L_0 + C_L_ALPHA * alpha
    plate = 2.0 * math.copysign(1.0, alpha) * math.sin(alpha) ** 2 * math.cos(alpha)
    return (1.0 - sigma) * linear + sigma * plate


def quadratic_drag(alpha: float) -> float:
    """Beard & McLain eq 4.11: C_D_p + (C_L_0 + C_L_alpha alpha)^2 / (pi e AR)."""
    aspect = B_M**2 / S_M2
    return C_D_P + (C_L_0 + C_L_ALPHA * alpha) ** 2 / (math.pi * E_OSWALD * aspect)


def _alpha_points() -> list[float]:
    """Breakpoints, deg: 1 deg steps within +/-40 deg (the stall), coarser to +/-90."""
    inner = [float(a) for a in range(-40, 41)]
    outer = [float(a) for a in range(45, 91, 5)]
    return [-a for a in reversed(outer)] + inner + outer


def _table(name: str, fn: object, indent: str) -> str:
    rows = []
    for deg in _alpha_points():
        value = fn(math.radians(deg))  # type: ignore[operator]
        rows.append(f"{indent}    {math.radians(deg):9.5f} {value:10.5f}")
    body = "\n".join(rows)
    return (
        f'{indent}<table name="{name}">\n'
        f"{indent}  <independentVar>aero/alpha-rad</independentVar>\n"
        f"{indent}  <tableData>\n{body}\n{indent}  </tableData>\n"
        f"{indent}</table>"
    )


def _term(name: str, description: str, factors: list[str], coefficient: float) -> str:
    props = "\n".join(f"            <property>{f}</property>" for f in factors)
    return (
        f'        <function name="aero/coefficient/{name}">\n'
        f"          <description>{description}</description>\n"
        f"          <product>\n{props}\n"
        f"            <value>{coefficient:.5f}</value>\n"
        f"          </product>\n"
        f"        </function>"
    )


QS = ["aero/qbar-psf", "metrics/Sw-sqft"]
QSB = [*QS, "metrics/bw-ft"]
QSC = [*QS, "metrics/cbarw-ft"]


def aircraft_xml() -> str:
    """The fdm_config of small-uav."""
    lift_table = _table("CL_alpha_table", blended_lift, "            ")
    drag_table = _table("CD_alpha_table", quadratic_drag, "            ")
    lift = "\n".join(
        [
            '        <function name="aero/coefficient/CL_alpha">\n'
            "          <description>Lift, blended flat plate (eq 4.9)</description>\n"
            "          <product>\n"
            "            <property>aero/qbar-psf</property>\n"
            "            <property>metrics/Sw-sqft</property>\n"
            f"{lift_table}\n"
            "          </product>\n"
            "        </function>",
            _term(
                "CL_q",
                "Lift due to pitch rate",
                [*QS, "aero/ci2vel", "velocities/q-aero-rad_sec"],
                C_L_Q,
            ),
            _term("CL_de", "Lift due to elevator", [*QS, "fcs/elevator-pos-rad"], C_L_DELTA_E),
        ]
    )
    drag = "\n".join(
        [
            '        <function name="aero/coefficient/CD_alpha">\n'
            "          <description>Drag, quadratic polar (eq 4.11)</description>\n"
            "          <product>\n"
            "            <property>aero/qbar-psf</property>\n"
            "            <property>metrics/Sw-sqft</property>\n"
            f"{drag_table}\n"
            "          </product>\n"
            "        </function>",
        ]
    )
    side = "\n".join(
        [
            _term("CY_beta", "Side force due to sideslip", [*QS, "aero/beta-rad"], C_Y_BETA),
            _term(
                "CY_p",
                "Side force due to roll rate",
                [*QS, "aero/bi2vel", "velocities/p-aero-rad_sec"],
                C_Y_P,
            ),
            _term(
                "CY_r",
                "Side force due to yaw rate",
                [*QS, "aero/bi2vel", "velocities/r-aero-rad_sec"],
                C_Y_R,
            ),
            _term(
                "CY_da", "Side force due to aileron", [*QS, "fcs/left-aileron-pos-rad"], C_Y_DELTA_A
            ),
            _term("CY_dr", "Side force due to rudder", [*QS, "fcs/rudder-pos-rad"], C_Y_DELTA_R),
        ]
    )
    roll = "\n".join(
        [
            _term("Cl_beta", "Roll due to sideslip", [*QSB, "aero/beta-rad"], C_ELL_BETA),
            _term(
                "Cl_p",
                "Roll damping",
                [*QSB, "aero/bi2vel", "velocities/p-aero-rad_sec"],
                C_ELL_P,
            ),
            _term(
                "Cl_r",
                "Roll due to yaw rate",
                [*QSB, "aero/bi2vel", "velocities/r-aero-rad_sec"],
                C_ELL_R,
            ),
            _term(
                "Cl_da", "Roll due to aileron", [*QSB, "fcs/left-aileron-pos-rad"], C_ELL_DELTA_A
            ),
            _term("Cl_dr", "Roll due to rudder", [*QSB, "fcs/rudder-pos-rad"], C_ELL_DELTA_R),
        ]
    )
    pitch = "\n".join(
        [
            _term("Cm_0", "Pitch moment at zero alpha", QSC, C_M_0),
            _term("Cm_alpha", "Pitch due to alpha", [*QSC, "aero/alpha-rad"], C_M_ALPHA),
            _term(
                "Cm_q",
                "Pitch damping",
                [*QSC, "aero/ci2vel", "velocities/q-aero-rad_sec"],
                C_M_Q,
            ),
            _term("Cm_de", "Pitch due to elevator", [*QSC, "fcs/elevator-pos-rad"], C_M_DELTA_E),
        ]
    )
    yaw = "\n".join(
        [
            _term("Cn_beta", "Yaw due to sideslip", [*QSB, "aero/beta-rad"], C_N_BETA),
            _term(
                "Cn_p",
                "Yaw due to roll rate",
                [*QSB, "aero/bi2vel", "velocities/p-aero-rad_sec"],
                C_N_P,
            ),
            _term("Cn_r", "Yaw damping", [*QSB, "aero/bi2vel", "velocities/r-aero-rad_sec"], C_N_R),
            _term("Cn_da", "Yaw due to aileron", [*QSB, "fcs/left-aileron-pos-rad"], C_N_DELTA_A),
            _term("Cn_dr", "Yaw due to rudder", [*QSB, "fcs/rudder-pos-rad"], C_N_DELTA_R),
        ]
    )

    def channel(name: str, cmd: str, trim: str, outputs: list[tuple[str, float]]) -> str:
        scales = "\n".join(
            f'      <aerosurface_scale name="{name} {out.split("/")[1]}">\n'
            f"        <input>fcs/{name.lower()}-trim-sum</input>\n"
            f"        <gain>{sign * math.pi / 180.0:.8f}</gain>\n"
            f"        <range><min>{-SURFACE_RANGE_DEG}</min>"
            f"<max>{SURFACE_RANGE_DEG}</max></range>\n"
            f"        <output>{out}</output>\n"
            f"      </aerosurface_scale>"
            for out, sign in outputs
        )
        return (
            f'    <channel name="{name}">\n'
            f'      <summer name="{name.lower()}-trim-sum">\n'
            f"        <input>{cmd}</input>\n"
            f"        <input>{trim}</input>\n"
            f"        <clipto><min>-1</min><max>1</max></clipto>\n"
            f"      </summer>\n{scales}\n"
            f"    </channel>"
        )

    fcs = "\n".join(
        [
            channel(
                "Pitch",
                "fcs/elevator-cmd-norm",
                "fcs/pitch-trim-cmd-norm",
                [("fcs/elevator-pos-rad", 1.0)],
            ),
            channel(
                "Roll",
                "fcs/aileron-cmd-norm",
                "fcs/roll-trim-cmd-norm",
                [("fcs/left-aileron-pos-rad", 1.0), ("fcs/right-aileron-pos-rad", -1.0)],
            ),
            channel(
                "Yaw",
                "fcs/rudder-cmd-norm",
                "fcs/yaw-trim-cmd-norm",
                [("fcs/rudder-pos-rad", 1.0)],
            ),
        ]
    )
    return f"""<?xml version="1.0"?>
<!-- Generated by tools/make_small_uav.py: edit that file, not this one. -->
<fdm_config name="small-uav" version="2.0" release="ALPHA">
  <fileheader>
    <author>mavform</author>
    <description>Small fixed-wing UAV: the Aerosonde of Beard and McLain (2012)</description>
    <reference refID="BM2012" author="R. W. Beard, T. W. McLain"
      title="Small Unmanned Aircraft: Theory and Practice, Princeton University Press"
      date="2012"/>
    <note>
      Mass, inertia, geometry and aerodynamic coefficients: Appendix E, Table E.2
      (Aerosonde). Lift and drag: chapter 4, eq 4.9-4.11 (blended flat plate,
      M = {BLEND_M}, alpha0 = {ALPHA0_RAD} rad; quadratic polar, C_D_p = {C_D_P}, e = {E_OSWALD}),
      tabulated in alpha. Moments about the centre of gravity (AERORP = CG),
      body axes. Propeller: the authors' revised propulsion model (book
      supplement), D = {PROP_DIAMETER_M} m, C_T(J) and C_P(J) = 2 pi C_Q(J). Motor:
      {MOTOR_POWER_W:.0f} W electric (a choice of this model). Table E.2 signs kept as
      printed, including C_L_delta_e &lt; 0 and C_Y_delta_r &lt; 0.
      Surfaces: norm command +/-1 = +/-{SURFACE_RANGE_DEG:.0f} deg, no actuator lag.
      No landing gear: the vehicle that reaches the ground has crashed.
    </note>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> {S_M2} </wingarea>
    <wingspan unit="M"> {B_M} </wingspan>
    <chord unit="M"> {C_M} </chord>
    <location name="AERORP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
    <location name="VRP" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </metrics>

  <mass_balance negated_crossproduct_inertia="false">
    <ixx unit="KG*M2"> {JX} </ixx>
    <iyy unit="KG*M2"> {JY} </iyy>
    <izz unit="KG*M2"> {JZ} </izz>
    <ixz unit="KG*M2"> {JXZ} </ixz>
    <emptywt unit="KG"> {MASS_KG} </emptywt>
    <location name="CG" unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
  </mass_balance>

  <ground_reactions/>

  <propulsion>
    <engine file="small-uav-motor">
      <thruster file="small-uav-prop">
        <location unit="M"> <x> 0 </x> <y> 0 </y> <z> 0 </z> </location>
        <orient unit="DEG"> <roll> 0 </roll> <pitch> 0 </pitch> <yaw> 0 </yaw> </orient>
        <sense> 1 </sense>
      </thruster>
    </engine>
  </propulsion>

  <flight_control name="small-uav FCS">
{fcs}
  </flight_control>

  <aerodynamics>
    <axis name="LIFT">
{lift}
    </axis>
    <axis name="DRAG">
{drag}
    </axis>
    <axis name="SIDE">
{side}
    </axis>
    <axis name="ROLL">
{roll}
    </axis>
    <axis name="PITCH">
{pitch}
    </axis>
    <axis name="YAW">
{yaw}
    </axis>
  </aerodynamics>
</fdm_config>
"""


def motor_xml() -> str:
    """The electric motor: shaft power = throttle x MOTOR_POWER_W (JSBSim FGElectric)."""
    return f"""<?xml version="1.0"?>
<!-- Generated by tools/make_small_uav.py. -->
<electric_engine name="small-uav-motor">
  <power unit="WATTS"> {MOTOR_POWER_W} </power>
</electric_engine>
"""


def propeller_xml() -> str:
    """The fixed-pitch propeller: C_T(J), C_P(J) = 2 pi C_Q(J) from the quadratics."""
    js = [round(0.05 * k, 2) for k in range(0, 25)]
    ct = "\n".join(f"      {j:5.2f} {C_T[0] + C_T[1] * j + C_T[2] * j * j:9.5f}" for j in js)
    cp = "\n".join(
        f"      {j:5.2f} {2 * math.pi * (C_Q[0] + C_Q[1] * j + C_Q[2] * j * j):9.5f}" for j in js
    )
    return f"""<?xml version="1.0"?>
<!-- Generated by tools/make_small_uav.py. Beard and McLain's revised propeller:
     C_T(J) = {C_T[0]} + ({C_T[1]}) J + ({C_T[2]}) J^2,
     C_Q(J) = {C_Q[0]} + {C_Q[1]} J + ({C_Q[2]}) J^2. -->
<propeller name="small-uav-prop">
  <ixx unit="KG*M2"> {PROP_IXX_KGM2} </ixx>
  <diameter unit="M"> {PROP_DIAMETER_M} </diameter>
  <numblades> 2 </numblades>
  <constspeed> 0 </constspeed>
  <table name="C_THRUST" type="internal">
    <tableData>
{ct}
    </tableData>
  </table>
  <table name="C_POWER" type="internal">
    <tableData>
{cp}
    </tableData>
  </table>
</propeller>
"""


def main() -> int:
    """Write the three files under sim_vehicle/dynamics/aircraft_data/."""
    files = {
        ROOT / "aircraft" / "small-uav" / "small-uav.xml": aircraft_xml(),
        ROOT / "engine" / "small-uav-motor.xml": motor_xml(),
        ROOT / "engine" / "small-uav-prop.xml": propeller_xml(),
    }
    for path, text in files.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        sys.stdout.write(f"wrote {path}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
