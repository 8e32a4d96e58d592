"""Networks of PPH: backbone T_B, segmentation T_S, keypoint transformer T_R + T_Y, lifter T_X.

Package-wide conventions:

* Keypoints are row vectors ``(B, K, 2)`` / ``(B, K, 3)`` with a ``(B, K)`` bool mask beside them.
  K is the *global* keypoint count (all categories' keypoints concatenated in a fixed order);
  ``class_mask (B, K)`` marks the sample's category keypoints (the paper's zeta_z, eq. 2).
* 2D keypoints are normalised image coordinates in [0, 1]: ``x_n = (x_pix + 0.5) / W``,
  ``y_n = (y_pix + 0.5) / H`` (x right, y down). 3D keypoints are in the camera frame in the same
  units: orthographic projection ``X[..., :2]``, z = depth.
* Segmentation classes: 0 background, 1..P the global planes, ``S = P + 1``; 255 = ignore.
"""

from pipeline.args.model import ModelArgs, ModelArgsError
from pipeline.nets.backbone import Backbone, build_backbone
from pipeline.nets.lifter import C3DPOLifter, LifterOutputs
from pipeline.nets.model import PPHNet, PPHOutputs, build_model
from pipeline.nets.segmentation import SegmentationDecoder
from pipeline.nets.transformer import KeypointTransformer, TransformerOutputs

__all__ = [
    "Backbone",
    "C3DPOLifter",
    "KeypointTransformer",
    "LifterOutputs",
    "ModelArgs",
    "ModelArgsError",
    "PPHNet",
    "PPHOutputs",
    "SegmentationDecoder",
    "TransformerOutputs",
    "build_backbone",
    "build_model",
]
