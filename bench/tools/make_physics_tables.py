"""Generate resources/physics/mass_attenuation.csv and spectra.csv from nist_transcribed.csv.

    .venv/bin/python bench/tools/make_physics_tables.py

1. Soft tissue (ICRU-44 composition) by the Bragg mixture rule from the transcribed NIST
   elemental values; its trace elements (Na, P, S, Cl, K: 1.3 % by mass), which are not in
   the transcribed table, are estimated by scaling aluminium's photoelectric part by
   (Z/13)^4 (A_Al/A) plus hydrogen's scattering per electron.
2. Tungsten-anode spectra at 60, 90 and 120 kVp with Kramers' law for the bremsstrahlung,
   N(E) dE ∝ Z (kVp − E) / E dE, plus the tungsten K lines (Kα2 57.98, Kα1 59.32,
   Kβ1 67.24 keV; relative 0.58 : 1 : 0.33) when kVp exceeds the K edge (69.525 keV), their
   strength ∝ (kVp/69.525 − 1)^1.63 (Green & Cosslett's exponent) normalised so that at
   100 kVp they are 4 % of the unfiltered bremsstrahlung photons (~10 % after filtration, the
   order of published W spectra), then filtered by 2.5 mm Al + 0.1 mm Cu. No anode self-absorption,
   no heel effect: an approximation, not SpekPy output.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
PHYS = ROOT / "resources" / "physics"

ICRU44_SOFT = {"H": 0.102, "C": 0.143, "N": 0.034, "O": 0.708,
               "Na": 0.002, "P": 0.003, "S": 0.003, "Cl": 0.002, "K": 0.003}
TRACE = {"Na": (11, 22.990), "P": (15, 30.974), "S": (16, 32.06), "Cl": (17, 35.45),
         "K": (19, 39.098)}
AL_Z, AL_A, H_ZA = 13, 26.982, 0.99212

K_EDGE = 69.525
K_LINES = ((57.98, 0.58), (59.32, 1.0), (67.24, 0.33))
K_FRACTION_100 = 0.04
FILTERS_MM = (("Al", 2.5, 2.699), ("Cu", 0.1, 8.96))
KVPS = (60, 90, 120)
PLA = {"H": 4 * 1.008 / 72.063, "C": 3 * 12.011 / 72.063, "O": 2 * 15.999 / 72.063}   # (C3H4O2)n


def read_table(path: Path) -> dict[str, np.ndarray]:
    rows = [r for r in csv.reader(path.open()) if r and not r[0].startswith("#")]
    head, data = rows[0], np.array(rows[1:], float)
    return {h: data[:, i] for i, h in enumerate(head)}


def loglog(e_grid, values, e):
    return np.exp(np.interp(np.log(e), np.log(e_grid), np.log(values)))


def soft_tissue(t: dict[str, np.ndarray]) -> np.ndarray:
    scatter_per_za = t["H"] / H_ZA
    photo_al = t["Al"] - scatter_per_za * AL_Z / AL_A
    mu = np.zeros_like(t["H"])
    for el, w in ICRU44_SOFT.items():
        if el in t:
            mu += w * t[el]
        else:
            z, a = TRACE[el]
            mu += w * (photo_al * (z / AL_Z) ** 4 * AL_A / a + scatter_per_za * z / a)
    return mu


def pla(t: dict[str, np.ndarray]) -> np.ndarray:
    """Polylactic acid (a 3D-printed cannula) by the mixture rule."""
    return sum(w * t[el] for el, w in PLA.items())


def spectra(t: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    e = np.arange(10.0, 151.0)                          # 1 keV bins, centres
    out = {}
    for kvp in KVPS:
        # photons per 1 keV bin: integrate (kvp - E)/E over the bin analytically
        lo, hi = np.clip(e - 0.5, 1e-3, kvp), np.clip(e + 0.5, 1e-3, kvp)
        brems = kvp * np.log(hi / lo) - (hi - lo)
        n = brems.copy()
        if kvp > K_EDGE:
            total_k = K_FRACTION_100 * brems.sum() * ((kvp / K_EDGE - 1) / (100 / K_EDGE - 1)) ** 1.63
            rel = sum(r for _, r in K_LINES)
            for ek, r in K_LINES:
                n[np.argmin(np.abs(e - ek))] += total_k * r / rel
        for el, mm, rho in FILTERS_MM:
            n *= np.exp(-loglog(t["energy_kev"], t[el], e) * rho * mm / 10.0)
        out[kvp] = n / n.sum()
    return e, out


def main() -> None:
    t = read_table(PHYS / "nist_transcribed.csv")
    soft = soft_tissue(t)
    with (PHYS / "mass_attenuation.csv").open("w", newline="") as f:
        f.write(
            "# Mass attenuation coefficients mu/rho (cm^2/g, total with coherent scattering) of the\n"
            "# DRR materials, on the NIST grid; interpolate log-log in energy.\n"
            "# Source: NIST X-ray Mass Attenuation Coefficients (J. H. Hubbell, S. M. Seltzer,\n"
            "#   NISTIR 5632, 1995; NIST SRD 126), the same data as NIST XCOM at these energies.\n"
            "# air, water, bone (Bone, Cortical ICRU-44), aluminium, copper: TRANSCRIBED from those\n"
            "#   tables (see nist_transcribed.csv for how, and its caveat: recalled, not downloaded).\n"
            "# soft_tissue: ICRU-44 soft tissue COMPUTED by the mixture rule from the transcribed\n"
            "#   elemental values (trace elements estimated) by bench/tools/make_physics_tables.py;\n"
            "#   expected within ~1 % of NIST's own table above 20 keV, ~2 % at 10-20 keV.\n"
            "# iron: TRANSCRIBED (the simulated steel K-wire / drill bit); pla: polylactic acid\n"
            "#   (C3H4O2)n, a 3D-printed cannula, COMPUTED by the mixture rule from H, C, O.\n"
            "# Generated file: edit nist_transcribed.csv or the script, then rerun the script.\n")
        w = csv.writer(f)
        w.writerow(["energy_kev", "air", "soft_tissue", "bone", "water", "aluminium", "copper", "iron", "pla"])
        plastic = pla(t)
        for i, e in enumerate(t["energy_kev"]):
            w.writerow([f"{e:g}", f"{t['air'][i]:.4g}", f"{soft[i]:.4g}",
                        f"{t['bone_cortical_icru44'][i]:.4g}", f"{t['water'][i]:.4g}",
                        f"{t['Al'][i]:.4g}", f"{t['Cu'][i]:.4g}", f"{t['Fe'][i]:.4g}", f"{plastic[i]:.4g}"])
    e, sp = spectra(t)
    with (PHYS / "spectra.csv").open("w", newline="") as f:
        f.write(
            "# Tungsten-anode X-ray spectra: relative photon fluence per 1 keV bin (bin centre\n"
            "#   energy_kev), each column summing to 1, at the tube exit after 2.5 mm Al + 0.1 mm Cu\n"
            "#   total filtration (a typical surgical C-arm with added copper).\n"
            "# MODEL, NOT MEASURED AND NOT SpekPy OUTPUT: Kramers' law bremsstrahlung\n"
            "#   (H. A. Kramers, Phil. Mag. 46, 836, 1923: N(E) ~ Z (kVp - E) / E) plus tungsten K lines\n"
            "#   (57.98, 59.32, 67.24 keV; 0.58 : 1 : 0.33) above the 69.525 keV K edge, their total\n"
            "#   ~ (kVp/69.525 - 1)^1.63 (Green & Cosslett) scaled to 4 % of the unfiltered\n"
            "#   bremsstrahlung photons at 100 kVp; filtration with the NIST mu/rho of Al and Cu in\n"
            "#   mass_attenuation.csv. No anode self-absorption or heel effect, so low energies are\n"
            "#   somewhat overestimated compared with SpekPy / TASMIP spectra of the same filtration.\n"
            "# Generated by bench/tools/make_physics_tables.py.\n")
        w = csv.writer(f)
        w.writerow(["energy_kev"] + [f"kvp{k}" for k in KVPS])
        for i, ei in enumerate(e):
            w.writerow([f"{ei:g}"] + [f"{sp[k][i]:.6e}" for k in KVPS])
    for k in KVPS:
        print(f"{k} kVp: mean energy {np.sum(e * sp[k]):.1f} keV")


if __name__ == "__main__":
    main()
