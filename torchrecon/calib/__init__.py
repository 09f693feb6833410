"""Rig calibration (a stage of its own, above the capture format) with OpenCV underneath: camera, monitor pose, monitor gamma, turntable axis,
relative pose of two ToF views; and the rig file they write.

- :func:`calibrate_camera`: intrinsics + distortion from photos of a checkerboard (or a ChArUco
  board where ``cv2.aruco`` exists), Zhang's method through ``cv2.calibrateCamera``; the RMS
  reprojection error is reported and judged (:func:`judge_rms`).
- :func:`monitor_pose`: the monitor's pose from one photo of a checkerboard shown ON the monitor
  (``torchrecon`` named image ``checker:N``), ``cv2.solvePnP`` on the known pixel pitch.
- :func:`fit_gamma`: ``measured = black + brightness * value ** gamma`` from photos of a grey
  ramp (``scipy.optimize.least_squares``).
- :func:`turntable_axis`: the axis from board poses at several turntable angles: every board
  corner moves on a circle about the axis (plane fit + algebraic circle fit, all corners at once).
- :func:`rigid_from_points` / :func:`tof_pose_from_marker`: ``T_view1_view2`` of two ToF views
  from matched 3D points (Kabsch), e.g. the corners of a board seen in both amplitude images.

The rig file (:mod:`torchrecon.capture.rig`, format ``torchrecon.rig`` version 1, JSON, written atomically) holds the
calibrated ``cameras`` (the :class:`~torchrecon.capture.format.CameraCalib` JSON of
capture.json), ``monitor`` (:class:`~torchrecon.capture.format.MonitorCalib` JSON), ``turntable``
(``axis_point``, ``axis_dir`` world metres) and ``tof`` (``T_view1_view2``), plus ``reports``
(what each calibration measured). ``torchrecon acquire --rig RIG.json`` copies it into the
capture's ``capture.json``; :func:`apply_to_capture` writes it into an existing capture.

Conventions: OpenCV pinhole (x right, y down, z forward), poses ``T_a_b`` map points of frame b
into frame a, metres, radians. The board frame: origin at the first inner corner, x along the
board's first corner row, z into the board. The monitor frame: origin at the screen centre, x
along increasing column, y along increasing row, z away from the viewer; pixel centres at
integer (row, col).
"""

from torchrecon.calib.board import Board, detect_board
from torchrecon.calib.camera import (
    RMS_ACCEPTABLE,
    RMS_GOOD,
    CameraCalibration,
    calibrate_camera,
    judge_rms,
)
from torchrecon.calib.gamma import GammaFit, fit_gamma
from torchrecon.calib.monitor import (
    PoseEstimate,
    board_pose,
    monitor_checker_corners,
    monitor_pose,
    monitor_rc_to_metric,
    screen_mask,
)
from torchrecon.calib.tof_pose import rigid_from_points, rotation_angle_deg, tof_pose_from_marker
from torchrecon.calib.turntable_axis import AxisFit, turntable_axis

__all__ = [
    "Board",
    "detect_board",
    "RMS_ACCEPTABLE",
    "RMS_GOOD",
    "CameraCalibration",
    "calibrate_camera",
    "judge_rms",
    "PoseEstimate",
    "board_pose",
    "monitor_checker_corners",
    "monitor_pose",
    "monitor_rc_to_metric",
    "screen_mask",
    "GammaFit",
    "fit_gamma",
    "AxisFit",
    "turntable_axis",
    "rigid_from_points",
    "rotation_angle_deg",
    "tof_pose_from_marker",
]
