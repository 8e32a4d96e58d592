# Built-in hull set "synthetic": the five categories of the procedural dataset, modelled on
# PASCAL3D+ classes and named as there. Each plane is an ordered polygon over keypoint names.
# Canonical frame of the templates (pipeline.synth.templates): x = object's right,
# y = up, z = object's front; "left"/"right" are the object's own sides.
categories:
  car:
    keypoints: [left_back_trunk, left_back_wheel, left_front_light, left_front_wheel,
                right_back_trunk, right_back_wheel, right_front_light, right_front_wheel,
                upper_left_rearwindow, upper_left_windshield, upper_right_rearwindow,
                upper_right_windshield]
    planes:
      left: [left_back_trunk, left_back_wheel, left_front_wheel, left_front_light,
             upper_left_windshield, upper_left_rearwindow]
      right: [right_back_trunk, right_back_wheel, right_front_wheel, right_front_light,
              upper_right_windshield, upper_right_rearwindow]
      roof: [upper_left_rearwindow, upper_left_windshield, upper_right_windshield,
             upper_right_rearwindow]
      front: [left_front_light, right_front_light, upper_right_windshield, upper_left_windshield]
      back: [left_back_trunk, right_back_trunk, upper_right_rearwindow, upper_left_rearwindow]
  chair:
    keypoints: [back_upper_left, back_upper_right, leg_lower_left, leg_lower_right,
                leg_upper_left, leg_upper_right, seat_lower_left, seat_lower_right,
                seat_upper_left, seat_upper_right]
    planes:
      left: [leg_lower_left, seat_lower_left, seat_upper_left, back_upper_left, leg_upper_left]
      right: [leg_lower_right, seat_lower_right, seat_upper_right, back_upper_right,
              leg_upper_right]
      seat: [seat_lower_left, seat_upper_left, seat_upper_right, seat_lower_right]
      back: [seat_upper_left, back_upper_left, back_upper_right, seat_upper_right]
  diningtable:
    keypoints: [leg_lower_left, leg_lower_right, leg_upper_left, leg_upper_right,
                top_lower_left, top_lower_right, top_upper_left, top_upper_right]
    planes:
      top: [top_lower_left, top_lower_right, top_upper_right, top_upper_left]
      front: [leg_lower_left, top_lower_left, top_lower_right, leg_lower_right]
      back: [leg_upper_left, top_upper_left, top_upper_right, leg_upper_right]
      left: [leg_lower_left, top_lower_left, top_upper_left, leg_upper_left]
      right: [leg_lower_right, top_lower_right, top_upper_right, leg_upper_right]
  tvmonitor:
    keypoints: [back_bottom_left, back_bottom_right, back_top_left, back_top_right,
                front_bottom_left, front_bottom_right, front_top_left, front_top_right]
    planes:
      screen: [front_bottom_left, front_bottom_right, front_top_right, front_top_left]
      back: [back_bottom_left, back_bottom_right, back_top_right, back_top_left]
      left: [front_bottom_left, front_top_left, back_top_left, back_bottom_left]
      right: [front_bottom_right, front_top_right, back_top_right, back_bottom_right]
      top: [front_top_left, front_top_right, back_top_right, back_top_left]
      bottom: [front_bottom_left, front_bottom_right, back_bottom_right, back_bottom_left]
  sofa:
    keypoints: [front_bottom_left, front_bottom_right, left_bottom_back, right_bottom_back,
                seat_bottom_left, seat_bottom_right, seat_top_left, seat_top_right,
                top_left_corner, top_right_corner]
    planes:
      front: [front_bottom_left, front_bottom_right, seat_bottom_right, seat_bottom_left]
      seat: [seat_bottom_left, seat_bottom_right, seat_top_right, seat_top_left]
      backrest: [seat_top_left, seat_top_right, top_right_corner, top_left_corner]
      left: [front_bottom_left, seat_bottom_left, seat_top_left, top_left_corner,
             left_bottom_back]
      right: [front_bottom_right, seat_bottom_right, seat_top_right, top_right_corner,
              right_bottom_back]
      back: [left_bottom_back, top_left_corner, top_right_corner, right_bottom_back]
