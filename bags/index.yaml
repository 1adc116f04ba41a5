generator: python -m hacoll_ros.sim.human_demos
seed: 20190520
topic: /body_tracking_data
type: visualization_msgs/msg/MarkerArray
camera_frame: depth_camera_link
rate_hz: 30.0
tasks:
  short:
  - path: short/trial_00
    trial: 0
    duration_s: 8.621
    messages: 256
    frames_dropped: 3
    untracked_frames: 3
    passerby: true
  - path: short/trial_01
    trial: 1
    duration_s: 10.741
    messages: 319
    frames_dropped: 4
    untracked_frames: 3
    passerby: false
  - path: short/trial_02
    trial: 2
    duration_s: 11.489
    messages: 340
    frames_dropped: 5
    untracked_frames: 5
    passerby: false
  - path: short/trial_03
    trial: 3
    duration_s: 8.011
    messages: 235
    frames_dropped: 6
    untracked_frames: 3
    passerby: true
  - path: short/trial_04
    trial: 4
    duration_s: 10.511
    messages: 307
    frames_dropped: 9
    untracked_frames: 7
    passerby: false
  - path: short/trial_05
    trial: 5
    duration_s: 10.504
    messages: 314
    frames_dropped: 2
    untracked_frames: 4
    passerby: true
  - path: short/trial_06
    trial: 6
    duration_s: 9.318
    messages: 268
    frames_dropped: 12
    untracked_frames: 7
    passerby: true
  - path: short/trial_07
    trial: 7
    duration_s: 8.846
    messages: 265
    frames_dropped: 1
    untracked_frames: 7
    passerby: true
  - path: short/trial_08
    trial: 8
    duration_s: 9.292
    messages: 275
    frames_dropped: 4
    untracked_frames: 8
    passerby: false
  - path: short/trial_09
    trial: 9
    duration_s: 9.22
    messages: 272
    frames_dropped: 5
    untracked_frames: 5
    passerby: false
  - path: short/trial_10
    trial: 10
    duration_s: 9.686
    messages: 291
    frames_dropped: 0
    untracked_frames: 5
    passerby: true
  - path: short/trial_11
    trial: 11
    duration_s: 9.327
    messages: 280
    frames_dropped: 0
    untracked_frames: 5
    passerby: true
  - path: short/trial_12
    trial: 12
    duration_s: 9.818
    messages: 288
    frames_dropped: 7
    untracked_frames: 3
    passerby: false
  - path: short/trial_13
    trial: 13
    duration_s: 11.146
    messages: 327
    frames_dropped: 8
    untracked_frames: 7
    passerby: false
  - path: short/trial_14
    trial: 14
    duration_s: 11.63
    messages: 342
    frames_dropped: 7
    untracked_frames: 7
    passerby: false
  - path: short/trial_15
    trial: 15
    duration_s: 11.479
    messages: 341
    frames_dropped: 4
    untracked_frames: 7
    passerby: false
  - path: short/trial_16
    trial: 16
    duration_s: 10.498
    messages: 312
    frames_dropped: 3
    untracked_frames: 8
    passerby: false
  - path: short/trial_17
    trial: 17
    duration_s: 8.277
    messages: 246
    frames_dropped: 3
    untracked_frames: 7
    passerby: false
  - path: short/trial_18
    trial: 18
    duration_s: 10.738
    messages: 320
    frames_dropped: 3
    untracked_frames: 5
    passerby: false
  - path: short/trial_19
    trial: 19
    duration_s: 11.423
    messages: 334
    frames_dropped: 9
    untracked_frames: 5
    passerby: true
  long:
  - path: long/trial_00
    trial: 0
    duration_s: 14.013
    messages: 418
    frames_dropped: 3
    untracked_frames: 7
    passerby: false
  - path: long/trial_01
    trial: 1
    duration_s: 16.907
    messages: 501
    frames_dropped: 7
    untracked_frames: 8
    passerby: false
  - path: long/trial_02
    trial: 2
    duration_s: 19.781
    messages: 587
    frames_dropped: 7
    untracked_frames: 5
    passerby: false
  - path: long/trial_03
    trial: 3
    duration_s: 19.655
    messages: 574
    frames_dropped: 16
    untracked_frames: 3
    passerby: false
  - path: long/trial_04
    trial: 4
    duration_s: 17.524
    messages: 522
    frames_dropped: 4
    untracked_frames: 8
    passerby: false
  - path: long/trial_05
    trial: 5
    duration_s: 17.826
    messages: 531
    frames_dropped: 4
    untracked_frames: 3
    passerby: false
  - path: long/trial_06
    trial: 6
    duration_s: 16.185
    messages: 480
    frames_dropped: 6
    untracked_frames: 6
    passerby: false
  - path: long/trial_07
    trial: 7
    duration_s: 15.505
    messages: 458
    frames_dropped: 8
    untracked_frames: 3
    passerby: false
  - path: long/trial_08
    trial: 8
    duration_s: 15.032
    messages: 438
    frames_dropped: 13
    untracked_frames: 2
    passerby: false
  - path: long/trial_09
    trial: 9
    duration_s: 17.093
    messages: 511
    frames_dropped: 2
    untracked_frames: 5
    passerby: false
  - path: long/trial_10
    trial: 10
    duration_s: 15.622
    messages: 463
    frames_dropped: 6
    untracked_frames: 7
    passerby: false
  - path: long/trial_11
    trial: 11
    duration_s: 15.273
    messages: 455
    frames_dropped: 4
    untracked_frames: 4
    passerby: true
  - path: long/trial_12
    trial: 12
    duration_s: 14.039
    messages: 415
    frames_dropped: 7
    untracked_frames: 3
    passerby: false
  - path: long/trial_13
    trial: 13
    duration_s: 15.381
    messages: 460
    frames_dropped: 2
    untracked_frames: 4
    passerby: true
  - path: long/trial_14
    trial: 14
    duration_s: 15.576
    messages: 462
    frames_dropped: 6
    untracked_frames: 3
    passerby: false
  - path: long/trial_15
    trial: 15
    duration_s: 16.467
    messages: 485
    frames_dropped: 10
    untracked_frames: 3
    passerby: false
  - path: long/trial_16
    trial: 16
    duration_s: 17.239
    messages: 510
    frames_dropped: 8
    untracked_frames: 6
    passerby: false
  - path: long/trial_17
    trial: 17
    duration_s: 16.757
    messages: 491
    frames_dropped: 12
    untracked_frames: 6
    passerby: false
  - path: long/trial_18
    trial: 18
    duration_s: 18.294
    messages: 544
    frames_dropped: 5
    untracked_frames: 7
    passerby: false
  - path: long/trial_19
    trial: 19
    duration_s: 16.11
    messages: 476
    frames_dropped: 8
    untracked_frames: 2
    passerby: false
  reach:
  - path: reach/trial_00
    trial: 0
    duration_s: 11.327
    messages: 338
    frames_dropped: 2
    untracked_frames: 8
    passerby: false
    base_task: short
    reach:
      hand: right
      start_s: 5.477
      arrive_s: 6.086
      leave_s: 7.519
      end_s: 8.214
      target_world:
      - -0.0318
      - 0.4499
      - 0.1499
      robot_task: a_to_b
      path_fraction: 0.7375
      hand_to_path_m: 0.0
  - path: reach/trial_01
    trial: 1
    duration_s: 9.701
    messages: 287
    frames_dropped: 5
    untracked_frames: 8
    passerby: false
    base_task: short
    reach:
      hand: right
      start_s: 4.182
      arrive_s: 4.873
      leave_s: 5.882
      end_s: 6.62
      target_world:
      - -0.0318
      - 0.4499
      - 0.1499
      robot_task: a_to_b
      path_fraction: 0.7375
      hand_to_path_m: 0.0
  - path: reach/trial_02
    trial: 2
    duration_s: 9.217
    messages: 275
    frames_dropped: 2
    untracked_frames: 6
    passerby: true
    base_task: short
    reach:
      hand: right
      start_s: 3.29
      arrive_s: 3.974
      leave_s: 4.988
      end_s: 5.661
      target_world:
      - 0.0291
      - 0.4501
      - 0.1499
      robot_task: a_to_b
      path_fraction: 0.6875
      hand_to_path_m: 0.0
  - path: reach/trial_03
    trial: 3
    duration_s: 9.399
    messages: 279
    frames_dropped: 3
    untracked_frames: 6
    passerby: false
    base_task: short
    reach:
      hand: right
      start_s: 4.268
      arrive_s: 4.947
      leave_s: 6.002
      end_s: 6.63
      target_world:
      - -0.0318
      - 0.4499
      - 0.1499
      robot_task: a_to_b
      path_fraction: 0.7375
      hand_to_path_m: 0.0
