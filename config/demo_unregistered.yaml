# X-GuideAR console - the built-in demo WITHOUT the CT-marker registration: the CT is registered
# from the first AP and inlet X-rays ("Register from X-rays", 2D/3D). Research use only - not for
# clinical use. Everything but the registration block is config/default.yaml's (a test keeps it so).
# Units: mm, degrees, seconds. Every 4x4 is T_a_b: it maps points in frame b to frame a.

carm:                       # Siemens Cios Fusion class (DESIGN.md, "Clinical and device figures")
  name: Siemens Cios Fusion (class)
  sdd_mm: 1020.0            # source to detector
  source_to_isocenter_mm: 600.0
  detector_px: 1536         # square flat panel, 1536 x 1536 pixels ...
  pixel_spacing_mm: 0.194   # ... at 0.194 mm = 298 mm
  fov_diameter_mm: 298.0    # circular field of view on the detector
  # calibration_file: SOURCE.yaml   # from calibrate-carm: replaces T_C_Source (and K when refined)
  T_C_Source:               # X-ray source in the gantry-marker frame (from calibrate-carm)
    - [1.0, 0.0, 0.0, 120.0]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, -900.0]
    - [0.0, 0.0, 0.0, 1.0]

xray:
  source: sim               # sim | dicom | grabber | igtl
  image_to_detector: {flip_horizontal: false, flip_vertical: false, rotate_deg: 0, crop: null, scale: 1.0}
  exposure_s: 0.1           # per-shot exposure used for the fluoroscopy-time estimate
  latency_s: 0.0            # exposure to the image's arrival (a DICOM export's delay)
  image_px: 768             # simulated shots: half the detector's resolution
  calibration_error_mm: 1.7 # simulated calibration error, as reprojection error at the isocentre
  photons_per_pixel: 20000
  geometry_tolerance: 0.01  # warn when an image's own SDD / pixel spacing differ from carm's by more
  dicom:                    # source dicom: the C-arm's export folder, polled (engine/xray/dicom_source.py)
    {folder: "", settle_s: 1.0, scan_interval_s: 0.25, max_file_bytes: 536870912,
     intrinsics: file,        # K from the file's Imager Pixel Spacing and SDD (or: carm)
     polarity: auto,          # from the file's tags (or: attenuation | intensity)
     multiframe: last,        # a cine loop: its last frame (or: each)
     positioner_tolerance_deg: 5.0}   # file's positioner angles vs the tracked C-arm
  grabber:                  # source grabber: the C-arm monitor's video; outside fov_circle is blacked out
    {device: "0", roi: null, fov_circle: null, change_threshold: 6.0, still_threshold: 1.5,
     settle_frames: 5, settle_s: 0.2, bone_dark: true}
  igtl: {server: "igtl://127.0.0.1:18944", device: ""}   # source igtl: IMAGE messages

display: {flip_horizontal: false, flip_vertical: false, rotate_deg: 0, crop: null, scale: 1.0}

tool:                       # cannula, from pivot + spin calibration
  # calibration_file: TOOL.yaml     # from calibrate-pivot: replaces tip_mm (and n_tool after a spin)
  name: StraightTrack cannula
  tip_mm: [0.0, 0.0, 250.0]
  n_tool: [0.0, 0.0, 1.0]

markers:
  carm: CarmToTracker
  patient: PatientToTracker
  tool: CannulaToTracker
  calibration: CaliToTracker

tracking:
  source: sim               # sim | igtl://HOST:PORT | replay:FILE
  stale_after_s: 0.5        # SlicerIGT-style watchdog
  rigid_tol: 0.001          # tracker matrices further from rigid than this are rejected
  sim:                      # the simulated OR (engine/tracking/sim_or.py)
    noise_mm: 0.15          # RMS of the 3D position error
    noise_deg: 0.05         # RMS of the rotation error
    latency_s: 0.02
    rate_hz: 60
    dropout_per_s: 0.0      # random single-marker dropouts ("not visible")
    dropout_s: 0.3
    seed: 0
    ct_center_in_room_mm: [0.0, 0.0, 1000.0]   # prone, head toward room +x; the CT centre lies here
  igtl:                     # OpenIGTLink client limits (engine/tracking/igtl_client.py)
    max_body_bytes: 67108864          # any message (64 MiB: images)
    max_transform_body_bytes: 65536   # TRANSFORM with its metadata
    queue_size: 10000
    connect_timeout_s: 2.0
    read_timeout_s: 2.0     # a message that has begun must finish within this
    reconnect_min_s: 0.1    # back-off doubles up to reconnect_max_s
    reconnect_max_s: 5.0

ct:
  path: phantom             # the built-in pelvis phantom, or a NIfTI / NRRD / DICOM folder path
  phantom_voxel_mm: 1.0
  allow_non_ct: false       # true: load volumes that fail the CT plausibility rules (research data;
                            # engine/ct/plausibility.py); NaN, bad geometry, truncation: always refused

registration:               # as in most hospitals: the CT was taken days before, without the patient marker
  state: unknown            # the phantom's reference frame in the CT is not used: no DRR preview, no
                            # guidance until "Register from X-rays" once AP and inlet are accepted
  marker_file: null         # the frame's MARKER.json; null: the demo's built-in frame (marker_ct.py)
  # file: REG.yaml                  # from register-markers: replaces state and T_P_Pre
  T_P_Pre:                  # used with state known: where the demo phantom's frame is (what markers finds)
    - [0.0, 1.0, 0.0, -135.0]
    - [1.0, 0.0, 0.0, -58.0]
    - [0.0, 0.0, -1.0, 46.0]
    - [0.0, 0.0, 0.0, 1.0]

registration_xray:          # 2D/3D registration from X-rays (register-xray, engine/registration_xray)
  levels:                   # coarse to fine: image size (longer side), DRR step, blur, optimiser
    - {size_px: 64, step_mm: 4.0, blur_px: 1.0, optimiser: cmaes, sigma: 6.0, max_evals: 800, gradient_weight: 0.5}
    - {size_px: 128, step_mm: 3.0, blur_px: 1.0, optimiser: powell, sigma: 0.5, max_evals: 150, gradient_weight: 0.5}
  popsize: 12               # CMA-ES population
  search_mm: 40.0           # the search box around the start (translation, rotation about the anatomy)
  search_deg: 30.0
  bone_threshold_hu: 150    # the anatomy's centre: centroid of the bone
  min_similarity: 0.8       # refuse below (calibrated on simulated shots only: check on real ones)
  max_similarity_gap: 0.15  # refuse a shot this far below the best shot
  max_disagreement_mm: 2.0  # refuse when a shot registered alone moves the anatomy this far in its image
  check_evals: 60           # evaluations of that single-shot check
  min_beam_angle_deg: 15.0  # refuse one shot, or shots whose beams span less (depth undetermined)
  seed: 0

drr:
  backend: auto             # auto (CUDA when available) | cpu | torch
  mode: poly
  step_mm: 1.0
  preview_px: 256
  coarse_scale: 0.5
  coarse_step_mm: 2.0
  still_s: 0.25
  kvp: 90
  air_threshold_hu: -800
  bone_threshold_hu: 200
  bone_dark: true           # bone dark on a bright background, as a C-arm display shows it

assessment:                 # maximum safe screw diameter (engine/assessment; DESIGN.md "assess")
  bone_hu: 150              # bone mask threshold
  component_fraction: 0.05  # keep connected bone components at least this fraction of the largest
  closing_mm: 2.0           # ball radius (mm) of the closing that shuts the sacroiliac joint
  slice_fill_max_mm2: 25    # holes up to this area are filled per axial slice (3D holes always)
  cortex_mm: 2.0            # the cortical wall: this shell inside the outer bone surface
  exclude_mm: 20.0          # the first 20 mm of the screw are not assessed (paper, sec. 3.4)
  step_mm: 0.25             # sampling step along the screw
  lengths_mm: [60, 90]
  entry_search_mm: 150      # live cannula axis: how far ahead of the tip the bone surface is sought
  cache_folder: ~/.cache/xguidear/distance-maps   # one distance map per CT and mask settings
  planned_screw_diameter_mm: 7.5   # live verdict: "tight" (amber) below this + tight_margin_mm,
  tight_margin_mm: 1.0             # "breach" (red) when the screw's axis enters the wall, else "ok"
  planned_screw_length_mm: 90      # the screw the verdict is for (one of lengths_mm)

guidance:                   # target C-arm poses for AP, inlet, teardrop; the move left (engine/guidance.py)
  inlet_tilt_deg: 22.5      # the demo phantom's anterior S1 and S2 cortices overlap at 22.5 deg (clinical 12-38)
  posterior_pre: [0.0, 1.0, 0.0]   # the pelvis's posterior and superior axes in the CT (LPS)
  superior_pre: [0.0, 0.0, 1.0]
  tolerance_deg: 1.0        # view reached: orbital and angular within this ...
  tolerance_mm: 5.0         # ... and lift, in/out and the wig-wag's isocentre travel within this
  T_S_Base: null            # C-arm base in the tracker frame; null: the simulated OR's (sim) or a reference pose
  target_view_drr: true     # render the target view's DRR beside the live preview

threads: {numba: 2, torch: 1, background_nice: 15}   # workers yield the cores to the GUI (Linux nice)

ui:                         # the console's drawing budget (software OpenGL is slow without a GPU)
  view3d_max_hz: 3.0        # the 3D view redraws at most this often while things move
  view3d_multisamples: 0    # anti-aliasing; 4-8 on a workstation with a GPU
  bone_mesh_triangles: 40000

session:
  folder: ~/xguidear-sessions
  min_free_gb: 2.0
  share_bilateral_views: true   # an accepted AP or inlet shot serves both sides

report:
  include_patient_identity: false
