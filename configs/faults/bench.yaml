# The integrator's bench: every fault class of drivers/can/faults.py on the HIL mission,
# each with the reaction the protection is built for (drivers/can/e2e.py: CRC-8, a 4-bit
# alive counter, the motor node's 450 ms watchdog; the controller's feedback listener
# and its 0.6 s stale-feedback limit). `harness faults bench` runs it; docs/faults.md
# says why each expectation is what it is.
scenario: nominal.yaml
duration_s: 6.0
faults:
  # -- commands: what the motor node must catch ------------------------------------
  - name: drop_one
    kind: drop
    at_s: 2.0
    frames: 1
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [NONEWDATA, OKSOMELOST]}
  - name: drop_burst
    kind: drop
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: watchdog, reaction: stop, within_ms: 500}
  - name: delay_within_window
    kind: delay
    at_s: 2.0
    duration_s: 1.5
    delay_ms: 40
    jitter_ms: 20
    expect: {detected_by: none, reaction: ride_through}
  - name: delay_beyond_watchdog
    kind: delay
    at_s: 2.0
    duration_s: 1.0
    delay_ms: 600
    expect: {detected_by: watchdog, reaction: stop, within_ms: 500}
  - name: duplicate
    kind: duplicate
    at_s: 2.0
    frames: 4
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [REPEATED]}
  - name: reorder
    kind: reorder
    at_s: 2.0
    frames: 4
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [OKSOMELOST, WRONGSEQUENCE]}
  - name: corrupt_data
    kind: corrupt
    target: data
    at_s: 2.0
    frames: 1
    seed: 1
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [ERROR]}
  - name: corrupt_crc
    kind: corrupt
    target: crc
    at_s: 2.0
    frames: 1
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [ERROR]}
  - name: corrupt_counter
    kind: corrupt
    target: counter
    bits: 2
    recompute_crc: true        # a gateway that rewrites the frame and its CRC
    at_s: 2.0
    frames: 1
    seed: 3
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [WRONGSEQUENCE]}
  - name: corrupt_dlc
    kind: corrupt
    target: dlc
    at_s: 2.0
    frames: 1
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [ERROR]}
  - name: freeze_counter
    kind: freeze_counter
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: watchdog, reaction: stop, within_ms: 700, statuses: [REPEATED]}
  - name: stale_data
    kind: stale
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: none, reaction: ride_through}
  - name: masquerade
    kind: masquerade
    source: PanCommand
    at_s: 2.0
    frames: 1
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [ERROR]}
  - name: masquerade_consistent
    kind: masquerade
    source: PanCommand
    recompute_crc: true        # one that knows the E2E scheme: this frame's counter, a valid CRC
    at_s: 2.0
    frames: 1
    # accepted by design: the pan's velocity reads as the left wheel's and its Reserved bytes as the
    # right wheel's zero, in run mode; the node applies it and the wheels slow to rest within the period
    expect: {detected_by: none, reaction: stop, within_ms: 300}
  - name: insert_foreign
    kind: insert
    counter: repeat            # a sender replaying the bus's counter: each of its frames a repeat
    rate_hz: 20
    at_s: 2.02                 # 20 ms and more from every one of the controller's frames
    duration_s: 0.5
    expect: {detected_by: motor_node, reaction: ride_through, statuses: [REPEATED]}
  - name: babbling_idiot
    kind: babble
    babble_id: 0x010
    rate_hz: 5000              # fills a 500 kbit/s bus: lower priorities starve
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: watchdog, reaction: stop, within_ms: 500}
  - name: bus_off
    kind: block
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: watchdog, reaction: stop, within_ms: 500}
  # -- feedback: what the controller's side must catch -----------------------------
  - name: feedback_lost
    kind: drop
    frame: WheelPositionFeedback
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: feedback, reaction: stop, within_ms: 1000, statuses: [NONEWDATA]}
  - name: feedback_frozen_counter
    kind: freeze_counter
    frame: WheelPositionFeedback
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: feedback, reaction: stop, within_ms: 1000, statuses: [REPEATED]}
  - name: feedback_corrupt
    kind: corrupt
    frame: PanFeedback
    target: crc
    at_s: 2.0
    frames: 3
    expect: {detected_by: feedback, reaction: ride_through, statuses: [ERROR]}
  - name: feedback_stale_data
    kind: stale
    frame: WheelPositionFeedback
    at_s: 2.0
    duration_s: 1.0
    expect: {detected_by: none, reaction: ride_through}
  - name: feedback_delay
    kind: delay
    frame: WheelPositionFeedback
    at_s: 2.0
    duration_s: 1.0
    delay_ms: 300              # within the 0.6 s age limit
    # the onset is a gap (NONEWDATA), the window's end overtakes the late frames (WRONGSEQUENCE,
    # refused); the odometry runs 300 ms late meanwhile, which the controller does not know
    expect: {detected_by: feedback, reaction: ride_through, statuses: [NONEWDATA, WRONGSEQUENCE]}
  - name: feedback_duplicate
    kind: duplicate
    frame: WheelPositionFeedback
    at_s: 2.0
    frames: 4
    expect: {detected_by: feedback, reaction: ride_through, statuses: [REPEATED]}
  - name: feedback_reorder
    kind: reorder
    frame: WheelPositionFeedback
    at_s: 2.0
    frames: 4
    expect: {detected_by: feedback, reaction: ride_through, statuses: [OKSOMELOST, WRONGSEQUENCE]}
  - name: feedback_masquerade
    kind: masquerade
    frame: WheelPositionFeedback
    source: WheelSpeedFeedback
    at_s: 2.0
    frames: 1
    expect: {detected_by: feedback, reaction: ride_through, statuses: [ERROR]}
  - name: feedback_masquerade_consistent
    kind: masquerade
    frame: WheelPositionFeedback
    source: WheelSpeedFeedback
    recompute_crc: true        # accepted by design: the speeds read as positions for one frame
    at_s: 2.0
    frames: 1
    expect: {detected_by: none, reaction: ride_through}
