# SocketCAN on vcan0 with the emulator as a separate peer, paced by the wall clock.
# Install as /etc/smdob/site.yaml for systemd/smdob.service (which provides
# /run/smdob and /var/lib/smdob). For a real bus, set channel: can0 (systemd/80-can0.network).
bus:
  protocol: cia402
  interface: socketcan
  channel: vcan0
  bitrate_bps: 1000000
  load_ceiling: 0.80
  options: {}
nodes:
  - name: joint1
    eds: sim_bus/eds/smdob_emulated_drive.eds   # the emulated drive (relative: next to this file, or in the installed tree)
    profile: smdob-emulator    # its manufacturer objects: RPDO timeout 0x2010, SYNC echo 0x2011
    node_id: 1
    role: joint_torque
    joint_index: 0
    counts_per_rev: 65536
    rated_torque_nm: 1.27
    max_torque_nm: 3.81
    position_min_rad: "-pi"
    position_max_rad: "pi"
    velocity_max_rad_s: 20.0
  - name: joint2
    eds: sim_bus/eds/smdob_emulated_drive.eds   # the emulated drive (relative: next to this file, or in the installed tree)
    profile: smdob-emulator    # its manufacturer objects: RPDO timeout 0x2010, SYNC echo 0x2011
    node_id: 2
    role: joint_torque
    joint_index: 1
    counts_per_rev: 65536
    rated_torque_nm: 0.318
    max_torque_nm: 0.954
    position_min_rad: -2.6
    position_max_rad: 2.6
    velocity_max_rad_s: 20.0
  - name: spin3
    eds: sim_bus/eds/smdob_emulated_drive.eds   # the emulated drive (relative: next to this file, or in the installed tree)
    profile: smdob-emulator    # its manufacturer objects: RPDO timeout 0x2010, SYNC echo 0x2011
    node_id: 3
    role: spin_velocity
    joint_index: 2
    counts_per_rev: 65536
    rated_torque_nm: 0.0165
    max_torque_nm: 0.05
    velocity_max_rad_s: "1.2 * (20*pi)"
    spin_velocity_rad_s: "20*pi"
protocol:
  sdo_timeout_s: 0.5
  state_transition_timeout_s: 1.0
  drive_heartbeat_ms: 100
  master_heartbeat_ms: 50
  heartbeat_consumer_timeout_ms: 150
  rpdo_timeout_ms: 20
  abort_connection_option: 3
  master_node_id: 127
  # SYNC with a counter (0x1019 = 240); the drives echo its three low bits in statusword
  # bits 14, 15 and 8 (0x2011, the emulated drive's EDS), so a stale TPDO is recognised.
  # false for drives without such an echo.
  sync_counter_echo: true
tick:
  rate_hz: 1000
  clock: realtime
  # At 1 Mbit/s SYNC + 3 TPDOs take up to 460 us on the wire, plus the drives' reply
  # time; the 3 RPDOs (up to ~330 us) must be on the wire before the next SYNC. 0.6 T
  # leaves room for both at 1 kHz.
  feedback_deadline_fraction: 0.6
  actuation_delay_samples: 1
overrun:
  max_consecutive_misses: 3
  max_misses_per_s: 20
  max_feedback_timeouts: 3
realtime:
  sched_fifo_priority: 80      # the unit grants LimitRTPRIO=90 and CAP_SYS_NICE
  cpu_affinity: [1]
  lock_memory: true
  freeze_gc: true
  spin_wait_us: 100            # the last 100 µs before each tick awake: the SYNC leaves on time
job_limits:
  max_duration_s: 120.0
results_dir: /var/lib/smdob/results
control_socket:
  path: /run/smdob/control.sock
  group: smdob
  mode: "0660"
# Used by `smdob sim --site` (the emulator as its own process on vcan0), ignored by the daemon.
emulator:
  timing: realtime   # the plant runs on the wall clock, whatever the master does
