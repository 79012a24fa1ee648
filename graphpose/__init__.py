"""graphpose: 3D upper-body posture of a person holding a robot's stylus, from the robot's
trajectory and one camera's 2D keypoints, and its RULA score.

The model (body, camera, observations, noise) is defined once here; the backends in
``solvers`` consume it. Importing graphpose imports neither CasADi nor GTSAM.
"""

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__ = _version("graphpose")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

from graphpose.api import DeviationSummary as DeviationSummary
from graphpose.api import Estimate as Estimate
from graphpose.api import deviation as deviation
from graphpose.api import estimate as estimate
from graphpose.api import online_estimator as online_estimator
from graphpose.api import read_session as read_session
from graphpose.api import rula as rula
from graphpose.api import rula_distribution as rula_distribution
from graphpose.io.camera_file import read_camera as read_camera
from graphpose.io.camera_file import write_camera as write_camera
from graphpose.io.estimate_files import write_estimate as write_estimate
from graphpose.io.posture_file import read_posture_file as read_posture_file
from graphpose.model.camera import Camera as Camera
from graphpose.model.geometry import Transform as Transform
from graphpose.model.joints import JOINT_NAMES as JOINT_NAMES
from graphpose.model.joints import JOINTS as JOINTS
from graphpose.model.joints import Joint as Joint
from graphpose.model.kinematics import LANDMARKS as LANDMARKS
from graphpose.model.kinematics import SEGMENTS as SEGMENTS
from graphpose.model.kinematics import BodyModel as BodyModel
from graphpose.model.kinematics import Kinematics as Kinematics
from graphpose.model.kinematics import SegmentLengths as SegmentLengths
from graphpose.model.kinematics import forward_kinematics as forward_kinematics
from graphpose.model.kinematics import stylus_twist as stylus_twist
