"""Column layout of the simulator's lane arrays (one lane = one climate zone).

The closed-loop kernel keeps every zone's parameters, state, metric accumulators, energy
ledger and trace samples as rows of plain float64 matrices, addressed by the integer
constants below (module-level ints are compile-time constants for numba).  Units are given
next to each name; all flows are per m2 of floor.
"""

from __future__ import annotations

__all__ = [
    "LEDGER_NAMES",
    "METRIC_NAMES",
    "N_LEDGER",
    "N_METRIC",
    "N_PARAM",
    "N_STATE",
    "N_TRACE",
    "PARAM_NAMES",
    "STATE_NAMES",
    "TRACE_NAMES",
]

#: Lane parameters (units in comments).
PARAM_NAMES: tuple[str, ...] = (
    "c_th",  # thermal capacitance, J m-2 K-1
    "ua",  # envelope conductance, W m-2 K-1
    "g_leak",  # infiltration, m3 m-2 s-1 (= m s-1)
    "m_hum",  # moisture capacitance rho h C_hum, kg m-2
    "height",  # zone height, m
    "rho",  # dry-air density at site pressure, kg m-3
    "pressure",  # kPa
    "greenhouse",  # 1 greenhouse, 0 indoor
    "tau_cover",  # solar transmission of the cover, -
    "lai",  # leaf area index, m2 m-2
    "r_s_min",  # minimum stomatal resistance, s m-1
    "f_can",  # fraction of radiation absorbed by the canopy 1 - exp(-0.7 LAI), -
    "ppfd_lamp",  # lamp PPFD at the canopy, umol m-2 s-1
    "lamp_w",  # lamp electrical power, W m-2
    "lamp_rad_w",  # lamp PAR radiant flux, W m-2
    "lamp_ghi_off",  # greenhouse lamps off above this GHI, W m-2
    "lights_on_h",  # h, solar time
    "photoperiod_h",  # h
    "t_day",  # degC
    "t_night",  # degC
    "vpd_day",  # kPa
    "vpd_night",  # kPa
    "vpd_tol",  # kPa
    "co2_sp",  # ppm (lights on)
    "q_int",  # other internal gains (pumps, people), W m-2
    "fan_w",  # fan power, W m-2
    "q_heat",  # heating capacity, W m-2
    "q_cool",  # cooling capacity, W m-2
    "cop_cool",  # -
    "cop_heat",  # - (or fuel efficiency)
    "cop_slope",  # K-1
    "d_cap",  # dehumidification capacity, kg m-2 s-1
    "dehum_eff",  # L kWh-1
    "dehum_room",  # fraction of dehumidifier heat into the room, -
    "vent_max",  # m s-1
    "h_cap",  # humidification capacity, kg m-2 s-1
    "hum_kwh_kg",  # kWh kg-1
    "tau_sens",  # s
    "tau_dehum",  # s
    "tau_vent",  # s
    "tau_humid",  # s
    "dead_sens",  # s
    "dead_dehum",  # s
    "dead_vent",  # s
    "dead_humid",  # s
    "bias_t",  # cascade temperature shift per unit VPD output, K
    "kp_t",  # temperature loop gain, W m-2 K-1
    "ki_t",  # temperature loop integral gain, W m-2 K-1 s-1
    "ff_light",  # temperature feed-forward on (1) or off (0), -
    "q_cool_ref",  # cooling range of the temperature loop (greenhouse: vents at 5 K), W m-2
    "co2_inj",  # CO2 injection capacity, ppm m s-1
    "sig_t",  # sensor noise, K
    "sig_rh",  # %
    "sig_tleaf",  # K
    "sig_co2",  # ppm
    "sig_ppfd",  # relative, -
    "tau_meas",  # VPD measurement filter, s
    "tau_deriv",  # derivative filter, s
    "e_design",  # design transpiration, kg m-2 s-1
    "w_out_nom",  # nominal outdoor humidity ratio (annual mean dew point), kg kg-1
    "t_out_nom",  # nominal outdoor temperature (annual mean), degC
    "rcan_per_ppfd",  # radiation above canopy per PPFD, W umol-1 s
    "tau_c_factor",  # oracle closed-loop time constant / dead time, -
    # derived (plant.derive_params): reciprocals and per-step filter gains
    "inv_c_th", "inv_m_hum", "inv_height",  # K m2 J-1, m2 kg-1, m-1
    "dehum_j_kg", "humid_j_kg",  # electricity per kg of water, J kg-1
    "a_meas", "a_deriv",  # dt / (tau + dt) of the VPD and derivative filters, -
    "it_lim",  # temperature integrator clamp max(q_heat, q_cool_ref) / ki_t, K s
    "g_env",  # envelope + leakage conductance UA + rho c_p g_leak, W m-2 K-1
    "it_track",  # temperature anti-windup back-calculation gain dt / (ki_t T_t), K s per W m-2
    "dc_coef",  # surface condensation m_hum 0.622 / (p 60 s), kg m-2 s-1 kPa-1
    "inv_qcref",  # 1 / q_cool_ref, (W m-2)-1
    "a_sens", "a_dehum", "a_vent", "a_humid",  # actuator lag steps 1 - exp(-dt / tau), -
)  # fmt: skip
(
    P_CTH, P_UA, P_GLEAK, P_MH, P_HEIGHT, P_RHO, P_P, P_GH, P_TAUCOV, P_LAI, P_RSMIN,
    P_FCAN, P_PPFD_LAMP, P_LAMP_W, P_LAMP_RAD, P_LAMP_OFF, P_LON_H, P_PHOTO_H, P_T_DAY,
    P_T_NIGHT, P_VPD_DAY, P_VPD_NIGHT, P_VPD_TOL, P_CO2_SP, P_QINT, P_FAN, P_QHEAT,
    P_QCOOL, P_COP_C, P_COP_H, P_COP_SLOPE, P_DCAP, P_DEH_EFF, P_DEH_ROOM, P_VMAX, P_HCAP,
    P_HUM_KWH, P_TAU_S, P_TAU_D, P_TAU_V, P_TAU_H, P_DEAD_S, P_DEAD_D, P_DEAD_V, P_DEAD_H,
    P_BIAS_T, P_KP_T, P_KI_T, P_FF, P_QCREF, P_CO2_INJ, P_SIG_T, P_SIG_RH, P_SIG_TL, P_SIG_CO2,
    P_SIG_PPFD, P_TAU_M, P_TAU_DF, P_E_DESIGN, P_WOUT_NOM, P_TOUT_NOM, P_RCAN_PPFD, P_TAUC_F,
    P_INV_CTH, P_INV_MH, P_INV_H, P_DEH_J_KG, P_HUM_J_KG, P_A_MEAS, P_A_DERIV, P_ITLIM, P_GENV,
    P_ITTRACK, P_DC, P_INV_QCREF, P_A_S, P_A_D, P_A_V, P_A_H,
) = range(len(PARAM_NAMES))  # fmt: skip
N_PARAM = len(PARAM_NAMES)

#: Lane state.
STATE_NAMES: tuple[str, ...] = (
    "t_air",  # degC
    "w",  # humidity ratio, kg kg-1
    "co2",  # ppm
    "q_sens",  # sensible actuator output, W m-2 (+ heating)
    "y_dehum",  # dehumidifier output fraction, -
    "y_vent",  # vent opening, -
    "y_humid",  # humidifier output fraction, -
    "integ",  # VPD integrator, kPa s
    "integ_t",  # temperature integrator, K s
    "vpd_f",  # filtered measured VPD, kPa
    "deriv_f",  # filtered derivative of the measured VPD, kPa s-1
    "kp", "ki", "kd",  # current VPD-loop gains
    "m_t", "m_rh", "m_tleaf", "m_co2", "m_ppfd",  # last measurements
    "t_leaf",  # degC
    "leaf_vpd",  # kPa
    "ppfd",  # umol m-2 s-1
    "u",  # VPD-loop output, -1..1
    "v",  # temperature-loop output (heat flow demand), W m-2
    "target_prev",  # kPa
    "os_dir", "os_mag", "os_peak", "os_left",  # overshoot window
    "transp",  # last transpiration, kg m-2 s-1
    "u0",  # steady-state VPD-loop output estimate at the start, -
    "es",  # saturation vapour pressure at t_air, kPa
    "inv_cop_cool", "inv_cop_heat",  # 1 / current cooling and heating COP, -
    "i_lim",  # VPD integrator clamp 1 / Ki, kPa s
    "i_track",  # VPD anti-windup back-calculation gain dt / (Ki T_t), kPa s
    "vpd",  # true air VPD at the start of the last step, kPa
    "e_a",  # air vapour pressure (from w), kPa
)  # fmt: skip
(
    S_T, S_W, S_CO2, S_QS, S_YD, S_YV, S_YH, S_I, S_IT, S_YF, S_DF, S_KP, S_KI, S_KD, S_MT,
    S_MRH, S_MTL, S_MCO2, S_MPPFD, S_TL, S_LVPD, S_PPFD, S_U, S_V, S_TGT, S_OS_DIR,
    S_OS_MAG, S_OS_PEAK, S_OS_LEFT, S_E, S_U0, S_ES, S_COPC, S_COPH, S_ILIM, S_ITRACK,
    S_VPD, S_EA,
) = range(len(STATE_NAMES))  # fmt: skip
N_STATE = len(STATE_NAMES)

#: Metric accumulators (after the warm-up).
METRIC_NAMES: tuple[str, ...] = (
    "n", "sum_err", "sum_err2", "sum_abs_err", "in_band", "os_sum", "os_n",
    "e_cool", "e_heat", "e_dehum", "e_humid", "e_fan", "e_light",  # J m-2
    "transp", "sum_leaf_vpd", "sat_u", "sum_t_err2",
)  # fmt: skip
(
    M_N, M_SE, M_SE2, M_SAE, M_INB, M_OS_SUM, M_OS_N, M_E_COOL, M_E_HEAT, M_E_DEH, M_E_HUM,
    M_E_FAN, M_E_LIGHT, M_TRANSP, M_LVPD, M_SAT, M_TERR2,
) = range(len(METRIC_NAMES))  # fmt: skip
N_METRIC = len(METRIC_NAMES)

#: Energy ledger of the zone's total energy U = C_th T + L m_hum w (J m-2, whole run).
LEDGER_NAMES: tuple[str, ...] = (
    "light", "solar", "hvac_sensible", "internal", "dehum_to_room", "humid_to_room",
    "condensate_latent", "envelope", "vent_sensible", "vent_latent", "events_latent",
)  # fmt: skip
(
    L_LIGHT, L_SOLAR, L_HVAC, L_INT, L_DEH, L_HUM, L_COND, L_ENV, L_VSENS, L_VLAT, L_EVT,
) = range(len(LEDGER_NAMES))  # fmt: skip
N_LEDGER = len(LEDGER_NAMES)

#: Trace channels recorded every ``trace_every`` steps.
TRACE_NAMES: tuple[str, ...] = (
    "t_s", "t_air", "rh", "vpd", "target", "t_leaf", "co2", "ppfd", "u", "v", "q_sens",
    "y_dehum", "y_vent", "y_humid", "transp", "p_hvac", "p_light", "t_out", "kp", "ki", "kd",
    "x_t_air", "x_rh", "x_t_leaf", "x_co2", "x_ppfd", "x_e_vpd", "x_int_e_vpd",
    "true_t_air", "true_rh", "true_t_leaf", "true_co2", "true_ppfd", "true_e_vpd",
    "true_int_e_vpd", "w",
)  # fmt: skip
(
    T_TS, T_T, T_RH, T_VPD, T_TGT, T_TL, T_CO2, T_PPFD, T_U, T_V, T_QS, T_YD, T_YV, T_YH,
    T_E, T_PHVAC, T_PLIGHT, T_TOUT, T_KP, T_KI, T_KD, T_X0, T_X1, T_X2, T_X3, T_X4, T_X5,
    T_X6, T_XT0, T_XT1, T_XT2, T_XT3, T_XT4, T_XT5, T_XT6, T_W,
) = range(len(TRACE_NAMES))  # fmt: skip
N_TRACE = len(TRACE_NAMES)
