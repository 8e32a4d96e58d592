# Built-in hull set "pascal3d-fine": the supplement's ablation hulls (results marked with *).
# Identical to "pascal3d" (see that file for the conventions and the per-class choices) except
# for the two classes whose PPH "mostly depends on the annotator":
# - aeroplane: the wing-body rhombus is divided into a front part (nose to the wing tips) and
#   a back part (wing tips to the fin root): one more plane;
# - bicycle: each large side area is divided into 3 segments (rear: back hub, pedal, saddle
#   nose; frame: pedal, steering head, saddle nose; fork: pedal, front hub, steering head):
#   4 more planes.
categories:
  # aeroplane (ablation): the wing-body rhombus split along the wing tips into front and back.
  aeroplane:
    keypoints: [left_elevator, left_wing, noselanding, right_elevator, right_wing, rudder_lower,
                rudder_upper, tail]
    planes:
      body_front: [noselanding, left_wing, right_wing]
      body_back: [left_wing, rudder_lower, right_wing]
      left_tailplane: [rudder_lower, left_elevator, tail]
      right_tailplane: [rudder_lower, tail, right_elevator]
      fin: [rudder_lower, rudder_upper, tail]
  # car: the public planar-region example: both sides with their wheels, roof, front
  # (windshield and bonnet) and back (rear window and trunk); no floor.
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
  # tvmonitor: the closed frustum of the set: screen, back and the four sides.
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
  # sofa: front of the base, seat cushion, backrest, both arm sides and the back (the
  # profile of each side runs floor-seat-backrest top-floor).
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
  # motorbike: one side area per side (wheel hubs, steering head, seat front; the seat dips
  # below the tank), handlebar triangle, front (headlight over the front wheel) and rear
  # (seat back over the rear wheel), as C3DPO's stick figure connects them.
  motorbike:
    keypoints: [back_seat, front_seat, head_center, headlight_center, left_back_wheel,
                left_front_wheel, left_handle_center, right_back_wheel, right_front_wheel,
                right_handle_center]
    planes:
      left: [left_back_wheel, left_front_wheel, head_center, front_seat]
      right: [right_back_wheel, right_front_wheel, head_center, front_seat]
      handlebar: [left_handle_center, head_center, right_handle_center]
      front: [headlight_center, right_front_wheel, left_front_wheel]
      rear: [back_seat, left_back_wheel, right_back_wheel]
  # diningtable: rectangular tables (top_{lower,upper}_{left,right} corners) get the top and
  # four leg-to-top sides; round tables (top_up/down/left/right) get their own top, as the
  # supplement explains. A sample only ever defines one of the two tops (kp_defined).
  diningtable:
    keypoints: [leg_lower_left, leg_lower_right, leg_upper_left, leg_upper_right, top_down,
                top_left, top_lower_left, top_lower_right, top_right, top_up, top_upper_left,
                top_upper_right]
    planes:
      top: [top_lower_left, top_lower_right, top_upper_right, top_upper_left]
      front: [leg_lower_left, top_lower_left, top_lower_right, leg_lower_right]
      back: [leg_upper_left, top_upper_left, top_upper_right, leg_upper_right]
      left: [leg_lower_left, top_lower_left, top_upper_left, leg_upper_left]
      right: [leg_lower_right, top_lower_right, top_upper_right, leg_upper_right]
      round_top: [top_down, top_right, top_up, top_left]
  # chair: the public planar-region example: two side frames (front leg, seat edge, backrest,
  # back leg), the seat and the backrest; the region between the legs is part of each side.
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
  # bus: a box like the car's: front, back, roof and the two sides, each side carrying its
  # two wheel centres on its lower edge; no floor.
  bus:
    keypoints: [body_back_left_lower, body_back_left_upper, body_back_right_lower,
                body_back_right_upper, body_front_left_lower, body_front_left_upper,
                body_front_right_lower, body_front_right_upper, left_back_wheel,
                left_front_wheel, right_back_wheel, right_front_wheel]
    planes:
      front: [body_front_left_lower, body_front_right_lower, body_front_right_upper,
              body_front_left_upper]
      back: [body_back_left_lower, body_back_right_lower, body_back_right_upper,
             body_back_left_upper]
      roof: [body_front_left_upper, body_front_right_upper, body_back_right_upper,
             body_back_left_upper]
      left: [body_back_left_lower, left_back_wheel, left_front_wheel, body_front_left_lower,
             body_front_left_upper, body_back_left_upper]
      right: [body_back_right_lower, right_back_wheel, right_front_wheel,
              body_front_right_lower, body_front_right_upper, body_back_right_upper]
  # bottle: the front of the body (the label side: shoulder and base edges, each with its
  # front-centre point) and the shoulder up to the mouth.
  bottle:
    keypoints: [body, body_left, body_right, bottom, bottom_left, bottom_right, mouth]
    planes:
      front: [body_left, body, body_right, bottom_right, bottom, bottom_left]
      shoulder: [body_left, mouth, body_right, body]
  # boat: deck (gunwale outline), the two bow faces either side of the stem head-head_down,
  # the two hull sides down to the keel line head_down-tail, and the V transom at the stern.
  boat:
    keypoints: [head, head_down, head_left, head_right, tail, tail_left, tail_right]
    planes:
      deck: [head, head_right, tail_right, tail_left, head_left]
      left_bow: [head, head_left, head_down]
      right_bow: [head, head_down, head_right]
      left: [head_left, tail_left, tail, head_down]
      right: [head_right, head_down, tail, tail_right]
      stern: [tail_left, tail_right, tail]
  # bicycle (ablation): each side area as 3 segments fanned from the pedal.
  bicycle:
    keypoints: [head_center, left_back_wheel, left_front_wheel, left_handle, left_pedal_center,
                right_back_wheel, right_front_wheel, right_handle, right_pedal_center,
                seat_back, seat_front]
    planes:
      left_rear: [left_back_wheel, left_pedal_center, seat_front]
      left_frame: [left_pedal_center, head_center, seat_front]
      left_fork: [left_pedal_center, left_front_wheel, head_center]
      right_rear: [right_back_wheel, right_pedal_center, seat_front]
      right_frame: [right_pedal_center, head_center, seat_front]
      right_fork: [right_pedal_center, right_front_wheel, head_center]
      handlebar: [left_handle, head_center, right_handle]
      rear: [seat_back, left_back_wheel, right_back_wheel]
  # train: a long box: the front (head face, with head_top at the roof line), both sides and
  # the roof over the head, mid1, mid2 and tail cross-sections, and the back; mid1 and mid2
  # are vertices on the long edges (cross-sections, not edges between surfaces).
  train:
    keypoints: [head_left_bottom, head_left_top, head_right_bottom, head_right_top, head_top,
                mid1_left_bottom, mid1_left_top, mid1_right_bottom, mid1_right_top,
                mid2_left_bottom, mid2_left_top, mid2_right_bottom, mid2_right_top,
                tail_left_bottom, tail_left_top, tail_right_bottom, tail_right_top]
    planes:
      front: [head_left_bottom, head_right_bottom, head_right_top, head_top, head_left_top]
      left: [head_left_bottom, head_left_top, mid1_left_top, mid2_left_top, tail_left_top,
             tail_left_bottom, mid2_left_bottom, mid1_left_bottom]
      right: [head_right_bottom, head_right_top, mid1_right_top, mid2_right_top, tail_right_top,
              tail_right_bottom, mid2_right_bottom, mid1_right_bottom]
      roof: [head_left_top, head_top, head_right_top, mid1_right_top, mid2_right_top,
             tail_right_top, tail_left_top, mid2_left_top, mid1_left_top]
      back: [tail_left_bottom, tail_left_top, tail_right_top, tail_right_bottom]
