# bag_player: replay a rosbag2 bag with its recorded timing (hacoll_ros/nodes/bag_player.py)
# Keyed /**/bag_player: applies in any namespace (-r __ns:=/cell_a); a plain key would not.
/**/bag_player:
  ros__parameters:
    bag: bags/short/trial_00          # bag directory, bare .mcap or .db3
    rate: 1.0                         # playback speed factor
    loop: false                       # false: exit when done
    start_offset: 0.0                 # s after the bag start
    topics: []                        # names to play (leading / optional); [] = all
    remap: []                         # ['body_tracking_data:=/camera/body_tracking_data']
    qos_depth: 0                      # publisher history; 0 = per topic its message count
    max_publish_rate: 20000.0         # messages/s cap in bursts (best-effort subscribers); 0 = none
    wait_for_subscribers: 0           # wait for this many subscriptions per topic first
    wait_timeout: 10.0                # s
    delay: 0.0                        # s before the first message
    ack_timeout: 5.0                  # s at the end for reliable subscribers (DDS acks every ~3 s)
    restamp: false                    # true: header stamps = the player's clock at publication
                                      # (a replayed person is there now for the live readers);
                                      # false: the recorded stamps (history, refused too_old live)
    diagnostics_period: 1.0           # s, the node status on /diagnostics
