"""What the X-ray registration tests of the procedure and of the console share: optimiser
settings light enough for CI (``LIGHT`` converges on the 4 mm phantom, ``TINY`` is refused by
its similarity bar), the 4 mm phantom, and a config whose CT registration is unknown."""

import dataclasses

from engine.config import parse_config
from engine.ct.phantom import build_phantom
from engine.ct.source import LoadedCT

LIGHT = {"levels": [{"size_px": 64, "step_mm": 4.0, "optimiser": "cmaes", "sigma": 6.0, "max_evals": 400},
                    {"size_px": 96, "step_mm": 4.0, "optimiser": "powell", "sigma": 0.5, "max_evals": 100}],
         "check_evals": 30, "min_similarity": 0.7}
TINY = {"levels": [{"size_px": 48, "step_mm": 6.0, "optimiser": "powell", "sigma": 0.5, "max_evals": 20}],
        "check_evals": 4, "min_similarity": 0.999}


def phantom4_ct() -> LoadedCT:
    vol, plans = build_phantom(4.0)
    return LoadedCT(vol, plans, "phantom 4 mm")


def unregistered(cfg, session_folder, xreg, numba_threads=None):
    """``cfg`` with the registration unknown, ``xreg`` as ``registration_xray``, small images."""
    threads = cfg.threads if numba_threads is None else dataclasses.replace(cfg.threads, numba=numba_threads)
    return dataclasses.replace(
        cfg, registration=dataclasses.replace(cfg.registration, state="unknown"),
        registration_xray=parse_config({"registration_xray": xreg}).registration_xray,
        xray=dataclasses.replace(cfg.xray, image_px=128, calibration_error_mm=0.0),
        drr=dataclasses.replace(cfg.drr, preview_px=64, backend="cpu"),
        threads=threads,
        session=dataclasses.replace(cfg.session, folder=str(session_folder), min_free_gb=0.0))
