"""A C-arm that exports each X-ray as a DICOM file, late and in pieces, as real ones do.

At each exposure time (monotonic) it renders what the detector saw at the *true* pose — a
bright background (beam intensity) with dark dots where the fiducials project — bins it
2×2 (Imager Pixel Spacing twice the detector's), stores it as XA with Pixel Intensity
Relationship LIN (values grow with beam intensity), optionally rotated on the detector
(Field of View Rotation), and writes the file ``delay_s`` after the exposure in two pieces
``piece_gap_s`` apart. ``exposures`` lists (t_exposure, file name) as written."""

from __future__ import annotations

import threading
import time

import numpy as np

from engine.geometry import intrinsics, project


def dot_image(K, T_P_source, points_P, width, height, sigma_px=2.0, background=3000.0, depth=2500.0):
    """Beam intensity on the detector: dark Gaussian dots at the points' projections."""
    uv, ok = project(K, T_P_source, points_P)
    v, u = np.mgrid[:height, :width]
    img = np.full((height, width), background)
    for (pu, pv), good in zip(uv, ok):
        if good:
            img -= depth * np.exp(-((u - pu) ** 2 + (v - pv) ** 2) / (2 * sigma_px ** 2))
    return np.clip(img, 0, 4095).astype(np.uint16)


class DicomCArm:
    """Writes into ``folder``; ``start()`` runs the exposure schedule on a thread; ``join()``."""

    def __init__(self, truth, folder, times, *, sdd_mm=1020.0, detector_px=1536, pixel_mm=0.194, binning=2,
                 delay_s=1.0, piece_gap_s=0.3, rotations=(0, 90)):
        self.truth, self.folder, self.times = truth, folder, list(times)
        self.sdd, self.binning = sdd_mm, binning
        self.n = detector_px // binning
        self.spacing = pixel_mm * binning
        self.delay_s, self.piece_gap_s, self.rotations = delay_s, piece_gap_s, rotations
        self.K = intrinsics(sdd_mm / self.spacing, (self.n - 1) / 2, (self.n - 1) / 2)
        self.exposures: list[tuple[float, str]] = []
        self._thread = threading.Thread(target=self._run, name="test-carm-export")

    def start(self):
        self._thread.start()
        return self

    def join(self, timeout=30.0):
        self._thread.join(timeout)

    def _file(self, i: int, t_exp: float) -> bytes:
        from io import BytesIO

        from pydicom.dataset import Dataset, FileMetaDataset
        from pydicom.uid import ExplicitVRLittleEndian, generate_uid

        T = self.truth.T_P_source(t_exp)
        det = dot_image(self.K, T, self.truth.fiducials_P(), self.n, self.n)
        rot = self.rotations[i % len(self.rotations)]
        stored = np.ascontiguousarray(np.rot90(det, k=-rot // 90))           # turned clockwise on the detector
        ds = Dataset()
        ds.file_meta = FileMetaDataset()
        ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.12.1"   # XA
        ds.Modality = "XA"
        ds.StudyInstanceUID, ds.SeriesInstanceUID = generate_uid(), generate_uid()
        ds.set_pixel_data(stored, "MONOCHROME2", 12)
        ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
        ds.PixelIntensityRelationship = "LIN"
        ds.DistanceSourceToDetector = self.sdd
        ds.ImagerPixelSpacing = [self.spacing, self.spacing]
        ds.FieldOfViewRotation = str(rot)
        ds.FieldOfViewHorizontalFlip = "NO"
        ds.PatientName, ds.PatientID = "Test^Phantom", "PHANTOM-0001"
        buf = BytesIO()
        ds.save_as(buf, enforce_file_format=True)
        return buf.getvalue()

    def _run(self):
        for i, t_exp in enumerate(self.times):
            data = self._file(i, t_exp)                  # the exposure happens now; export follows
            name = f"XA{i:04d}.dcm"
            wait = t_exp + self.delay_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            path = self.folder / name
            with open(path, "wb") as f:
                f.write(data[: len(data) // 2])
                f.flush()
                time.sleep(self.piece_gap_s)
                f.write(data[len(data) // 2:])
            self.exposures.append((t_exp, name))
