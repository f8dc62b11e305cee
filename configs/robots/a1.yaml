# Unitree A1. Paper parameters (Section V-A) are marked "paper V-A"; every other value is
# ours, with its reason. The model itself (masses, inertias, limits) comes from the
# example-robot-data URDF, never from here.
name: a1
# The paper's values, by section as below: Section V-A verbatim, and the mechanisms it states
# (eq. 6's point obstacles, the LJ term of eq. 16 as written, RaiSim, blind robots...). The
# values in use are in the sections below; each one that differs is named under deviations with
# its reason (loading compares every field here and refuses an undocumented difference);
# `--preset paper` runs these values (quadflock run / eval).
paper:
  nmpc:
    q_p: [1.0e5, 1.0e5, 8.0e6]
    q_pdot: [5.0e5, 5.0e5, 8.0e6]
    q_theta: [1.0e4, 1.0e4, 1.0e4]
    q_omega: [1.0e4, 1.0e4, 1.0e4]
    p_scale: 100.0
    r: 1.0
    horizon: 10
    ts_s: 0.01
    solver: ipopt            # "CasADi ... along with IPOPT solver with 8 iterations"
    ipopt_max_iter: 8
    accel_lon_max_mps2: null # the paper bounds no acceleration
    accel_lat_max_mps2: null
  hocbf:
    d_th: 0.6
    alpha1: 0.1
    alpha2: 0.05
    formulation: min         # eq. 17: h = min(min_j h_ij, min_l h_il)
    obstacle_radius: false   # eq. 6: h^{i,l} = ||g(x^i) - o^l|| - d_th, obstacles as centre points o^l
    body_margin: false       # eq. 6: h^{i,j} = ||g(x^i) - g(x^j)|| - d_th, a COM distance in every pose
  consensus:
    eps: 50.0
    sigma: 0.85
    w: 1.0e9
    rho_lin_m: null          # eq. 16's LJ potential, unclipped
    goal_fade_m: 0.0         # w in eq. 15 throughout
    while_standing: true     # the LJ term in every local NMPC's cost
    yield_opposed: false     # between every pair, whichever way each walks
  deadlock:
    rule: none               # the paper's DNMPC alone
  reference:
    max_lead_m: null         # the planner's x_ref(t) as planned (its clock never held)
    max_lead_yaw_rad: null   # (the paper's robots follow the planner; a velocity command's yaw is never held either)
  gait:
    step_time_s: 0.18
    foot_edge_search_m: 0.0  # no foothold levelling
  contact:
    nmpc_cone: cone          # eq. 14's u in FC: the friction cone, sqrt(f_x^2 + f_y^2) <= mu f_z
    nmpc_fz_min_n: 0.0       # eq. 14's FC: a stance foot's f_z >= 0
  perception:
    terrain: blind           # proprioception only
  model:
    paper_mass_kg: 12.45
    srb_mass: paper          # the SRB model's mass is the A1's 12.45 kg (the paper gives no inertia)
  wbc:
    rate_hz: 1000.0          # the WBCs at 1 kHz
    hold_ticks: 1            # a QP every 1 ms tick
  simulator:
    engine: raisim           # "Numerical simulations are conducted in the RaiSim physics engine"
deviations:
  nmpc.q_theta: >-
    With the paper's 1e4 the trunk pitched nose-down to 0.23 rad over a 10 m MuJoCo walk
    (the SRB omits the legs' inertia and the NMPC trades the pitch error for GRF effort);
    1e6 holds |pitch| < 0.02 rad at 0.5 m/s.
  nmpc.solver: >-
    One SQP real-time iteration with HPIPM (sqp_hpipm) fits the 100 Hz step here; IPOPT with 8
    iterations (the paper's) is kept as nmpc.solver: ipopt to compare. HPIPM is called directly on
    the stance legs' forces (nmpc.hpipm_interface: direct, the same QP; casadi is CasADi's conic;
    docs/notes/nmpc.md).
  hocbf.formulation: >-
    Eq. 17's min of h kinks where the nearest pair switches inside the horizon: psi_2 of the min
    binds though each pair's own psi_2 is positive, and every fall of the corridor sweep's
    hocbf_dnmpc rows (seeds 72, 166, 172, 189, 192) came from it. One psi_2 >= 0 per pair walked
    all five, and seeds 0-49 of the sweep all still walk (docs/notes/lateral.md).
  nmpc.accel_lon_max_mps2: >-
    With no bound, a head-on standoff between two robots resolved in sideways lurches at up to
    1.09 m/s and roll +-0.5 rad and both fell (squeeze_wall; four-agent worlds 5 and 9 the same
    way): the NMPC swung the trunk with the whole friction cone. |sum f| / m <= 6 m/s^2 per axis
    of the trunk frame walks all three, and seeds 0-49 of the corridor sweep all still walk
    (docs/notes/lateral.md, docs/results/eval-2x20-seed0-hocbf-perpair-acc6/). Where the HOCBF
    needs more (a hard stop before a neighbour) the step is solved without it (docs/notes/nmpc.md).
  nmpc.accel_lat_max_mps2: >-
    The sideways half of the same bound (nmpc.accel_lon_max_mps2's reason): the lurches that
    tipped the squeezed robots were lateral. 3 m/s^2, not 6: at crowded goals a robot pressed
    between two neighbours answered at the 6 + 6 box's corner (8.5 m/s^2), moved its trotting
    pair's load onto one foot and rolled over (four agents, corridor seeds 4, 13, 19 at 64a1491).
    At 3 the 20-world four-agent sweep walks 18 / 20 against 15 / 20 (docs/notes/lateral.md,
    "Falls at crowded goals"; docs/results/eval-4x20-seed0-lat3/).
  contact.nmpc_cone: >-
    Ours from the start: the box |f_x|, |f_y| <= mu f_z (the usual linearised FC, around the
    circle) keeps every cone row of the RTI's QP linear and exact. The paper's friction cone
    (contact.nmpc_cone=cone, --preset paper) is one smooth row per leg, exact in IPOPT and
    linearised each step by the RTI; it has not yet been measured against the box in MuJoCo
    episodes.
  contact.nmpc_fz_min_n: >-
    Ours (issue 19): the NMPC plans at least 15 N on each stance foot, so the SRB, which cannot tell
    two feet sharing a load from one carrying it, does not put a trot's weight on one foot of its
    diagonal pair (four agents seed 15: f_z = (0, 250, 0, 0) N before a roll-over). The WBC's cone
    keeps 0. With deadlock.approach and step_when_bent: hocbf_dnmpc's two-agent corridor 50 walks
    50 / 50 (49 before), the four-agent corridor 20 19 / 20 with no fall, the four-agent team 20
    (blind) 13 / 20 against 8 / 20 (docs/notes/lateral.md, session 20).
  hocbf.obstacle_radius: >-
    The scenarios' obstacles are cylinders of radius r_l, not points: the obstacle's radius widens
    d_th in h^{i,l} (||g(x^i) - o^l|| - d_th - r_l) so that d_th is kept to its surface. The
    baselines' obstacle distances (euclid_lip's constraint, wbc_cbf's CBF rows) read the same switch.
  hocbf.body_margin: >-
    d_th on the COMs is not a body distance in every pose: two A1s nose to tail touch at about
    0.6 m (the rear thighs reach 0.33 m behind the COM, a swinging front foot 0.3 m ahead), side
    by side at 0.32 m. In the four-agent corridor sweep (docs/results/eval-4x20-seed0-acc6/)
    seeds 10 and 16 ended in body contacts at least COM distances of 0.602 and 0.636 m, every
    pair kept at or above d_th. A neighbour's d_th grows by max(0, c + clearance - d_th), c the
    centre distance at which two 0.60 x 0.32 m rectangles in the two robots' poses touch along
    the line between them (agent/cbf.py body_margin): 0.08 m nose to tail, 0 side by side or
    diagonally, growing at most body_margin_rate_mps. Measured: seeds 10 and 16 then walk; the
    whole sweep with it (docs/results/eval-4x20-seed0-bodymargin/) had no body contact, and falls
    instead (docs/notes/lateral.md). Off (false): the paper's COM distance alone.
  consensus.w: >-
    With the paper's 1e9 the LJ term outweighs tracking by ~1e6 (its radial stiffness
    w U''(2^(1/6) sigma) = 4e12 per stage against P_p = 1e7) and the OSDCP neighbours
    over-correct each other: on the SRB closed loop (two agents side by side) it diverged
    from 2 m (IPOPT-8 and RTI) and from 0.7 and 3 m (RTI), and from 1 m kept the distance
    only with 8 cm (RTI) / 30 cm (IPOPT) height RMS; 1e6 oscillated from 2 m and 3e5
    began to (0.06 m/s lateral velocity RMS) and overshot from 0.62 m. 1e5 brings two agents
    from 1 m to 0.954 m within 0.5 s and from 1.4 m within 2 s, both solvers, with the
    tracking of the consensus-off run (bench/nmpc.py run_consensus); stable from 0.62 to 3 m.
  consensus.rho_lin_m: >-
    Below sigma the LJ potential continues along its tangent (repulsion clipped to 24 eps/sigma):
    unclipped, two agents starting 0.62 m apart overshot to 1.10 m with 15 mm height RMS
    (clipped: 0.97 m, 2 mm).
  consensus.goal_fade_m: >-
    The LJ weight fades linearly to 0 over the reference's last 1 m to the goal: in four_agents
    (goals 1.2 m apart, LJ equilibrium 0.95 m) the term outweighed tracking near the goals and drew
    the arrived robots into a cluster (agent 4 ended 1.85 m off its goal).
  consensus.while_standing: >-
    A robot told to stand and standing on four feet cannot step toward the LJ well, only lean: a
    row of four standing 1.2 m apart leaned 15 cm into the pull over 1.5 s, tipped over its feet's
    edge and all four fell by 2.5 s.
  deadlock.rule: >-
    The CBFs say how near, never which way round: in intersect both robots pressed sideways into
    each other at 0.6 m and fell (7.4 s); the right-hand rule bends the reference round a
    neighbour or an obstacle (agent/deadlock.py).
  reference.max_lead_m: >-
    The plan's clock (the command's anchor) is held while the reference leads the robot by more
    than 0.25 m along its path: an NMPC that yields to a neighbour or an obstacle is not dragged
    along a reference that has run away (docs/notes/reference.md).
  reference.max_lead_yaw_rad: >-
    A velocity command's yaw anchor is turned back while it leads the robot's yaw by more than
    0.35 rad, so a robot that turns slower than commanded (a stumble, a push) is not yanked round;
    the planner's references carry no yaw command, so this acts on velocity-command scenarios only.
  gait.foot_edge_search_m: >-
    Footholds with a step within 4 cm move to the nearest level point (searched 8 cm round the
    nominal one): feet landing on 5 cm block edges slipped and tipped the trunk on random block
    worlds.
  perception.terrain: >-
    Blind is the paper's (footholds on the ground the feet found, touch-down by contact) and the
    default of `quadflock eval` (--perception blind; session 16: 29 / 30 team worlds, the one
    failure an arrival timeout, intersect and walk_rough blind reach, docs/notes/blind.md). `run`,
    `up` and the tests keep `map` (the scenario's exact height map for footholds) because the
    four-agent and corridor sweeps of the locomotion issue were measured on it; set
    perception.terrain=blind to run blind.
  model.srb_mass: >-
    The URDF (example-robot-data) sums to 13.74 kg, the paper's A1 to 12.45 kg; the SRB model uses
    the URDF's mass, the one MuJoCo simulates, with the URDF's locked inertia (the paper gives none).
  simulator.engine: >-
    Cannot run as written: the sim-host runs MuJoCo; RaiSim is not available here (contact, friction
    and actuator models differ from the paper's simulations).
model:
  urdf_package: example-robot-data
  urdf_relpath: robots/a1_description/urdf/a1.urdf
  paper_mass_kg: 12.45    # paper V-A: the A1's mass
  srb_mass: urdf          # the SRB model's mass: urdf (13.74 kg, the URDF's sum) | paper (paper_mass_kg). Deviation:
                          # MuJoCo simulates the URDF's 13.74 kg; the inertia is the URDF's either way (paper: none)
  foot_friction: 0.8      # paper: not given; rubber feet on wood/concrete
  foot_radius_m: 0.02     # the URDF's collision sphere
stand:
  q_leg: [0.0, 0.8, -1.6]     # hip, thigh, calf: trunk 0.29 m unloaded, ~0.28 m under the PD stand (paper: A1 height 0.28 m)
  q_lying: [0.0, 1.2, -2.6]   # start pose
  kp: 60.0                    # joint PD stand (paper: not given); holds the trunk in MuJoCo
  kd: 2.0
  stand_up_time_s: 1.0
  nominal_height_m: 0.28
safety:
  damping_kd: 5.0          # shim's damping mode, as the A1's own safety layer (paper: not given)
  fall_min_height_m: 0.12
  fall_max_tilt_rad: 1.0
  stop_max_tilt_rad: 1.0   # ours (paper: none): the agent's safety checker latches joint damping beyond this trunk tilt
                           # (agent/safety.py): a fallen robot's WBC fights the ground (QPs of 35-287 ms per 1 ms tick)
nmpc:
  horizon: 10              # paper V-A: N = 10
  ts_s: 0.01               # paper V-A: Ts = 10 ms
  q_p: [1.0e5, 1.0e5, 8.0e6]       # paper V-A: Q_p
  q_pdot: [5.0e5, 5.0e5, 8.0e6]    # paper V-A: Q_pdot
  q_theta: [1.0e6, 1.0e6, 1.0e6]   # paper V-A: Q_Theta = diag(1e4, 1e4, 1e4). Deviation: with 1e4 the trunk pitched nose-down to 0.23 rad over a 10 m MuJoCo walk (leg inertia the SRB omits); 1e6 holds |pitch| < 0.02
  q_omega: [1.0e4, 1.0e4, 1.0e4]   # paper V-A: Q_omega
  p_scale: 100.0           # paper V-A: P = 100 Q
  r: 1.0                   # paper V-A: R = I
  solver: sqp_hpipm        # paper V-A: IPOPT (solver: ipopt, 8 iterations). Deviation: one SQP-RTI step with HPIPM fits 100 Hz here
                           # (ipopt = paper V-A; sqp_hpipm = one SQP real-time iteration, HPIPM)
  ipopt_max_iter: 8        # paper V-A: IPOPT, 8 iterations, warm start
  cost_scale: 1.0e4        # paper: none. Exact rescaling: solvers see J / cost_scale (same minimiser)
  ipopt_mu_init: 0.1       # paper: not given; IPOPT's default initial barrier
  hpipm_mode: speed_abs    # sqp_hpipm only (paper: IPOPT); HPIPM stops on complementarity only
  hpipm_iter_max: 30
  hpipm_mu0: 10.0          # HPIPM's default initial barrier
  hpipm_tol: 1.0e-5        # HPIPM residual bounds, on the scaled cost
  hpipm_warm_start: true   # primal warm start from the shifted previous solution
  hpipm_inf: 1.0e4         # finite stand-in for infinite bounds (CasADi's 1e8 stalls HPIPM)
  hpipm_interface: direct  # ours: direct (HPIPM called directly, the swing legs' forces left out: the same QP, ~0.7x the
                           # RTI step; 20 / 20 two-agent team worlds, docs/notes/nmpc.md) | casadi (CasADi's conic, to 3966bf9)
  hpipm_min_resolve: true  # min-form HOCBF: re-linearise once when the nearest branch switched (psi_2 to -1.8e-3 without, -2e-5 with)
  accel_lon_max_mps2: 6.0  # paper: no bound. Deviation: |sum f_x| / m in the trunk frame of x0's yaw, every stage (accel/lon)
  accel_lat_max_mps2: 3.0  # paper: no bound. Deviation: |sum f_y| / m likewise (accel/lat), half the lon bound; see deviations
contact:                   # the friction cone of paper eq. 14's FC, read by the NMPC and the WBC (common/contact.py)
  mu: 0.6                  # paper: not given
  fz_max_n: 250.0          # paper: not given
  nmpc_cone: box           # paper eq. 14 FC (cone: the circular cone). Deviation: |f_x|, |f_y| <= mu f_z, linear rows; diamond = |f_x| + |f_y| <= mu f_z (MuJoCo's pyramidal cone)
  wbc_cone: diamond        # ours: the shape of MuJoCo's pyramidal cone (the box slid a braking foot: docs/notes/contact.md)
  nmpc_fz_min_n: 15.0      # paper: eq. 14's FC, f_z >= 0. Deviation: the least normal force the NMPC plans on a
                           # stance foot, so a trot's diagonal pair shares its load (0: off; see deviations)
gait:
  step_time_s: 0.18        # paper V-A: trot, 180 ms steps
  swing_apex_m: 0.08       # paper: not given
  raibert_k: 0.0           # paper: not given; foothold feedback k (v - v_des) on top of the capture-point term
  foot_reach_m: 0.15       # paper: not given; foothold clip radius around the hip at touch-down
  foot_edge_margin_m: 0.04 # ours (paper: none): a foothold with a step > foot_edge_step_m within this (2 cm foot
                           # + 2 cm landing error) moves to the nearest level point; feet landing on 5 cm block
                           # edges slipped and tipped the trunk on random block worlds
  foot_edge_search_m: 0.08 # ours: how far from the nominal foothold a level point is searched (0: off)
  foot_edge_step_m: 0.005  # ours: height change that counts as a step
  support_hold_frac: 0.25  # ours (touch-down by contact: blind): while a stance leg is late, the legs lifting stay
                           # down until it lands, for at most this fraction of their swing (0: lift on schedule).
                           # Without it a late foot left the trunk unsupported 50-70 ms a step (intersect blind:
                           # robot 1 fell at 4.15 s; with 0.25 both reach, tilt <= 0.35 rad)
  late_wait_s: 0.0         # ours (touch-down by contact): while a stance leg is late, the trot's clock waits, one
                           # NMPC step at a time, at most this long per late touch-down (0: off; docs/notes/blind.md)
  foothold_velocity_tau_s: 0.0  # ours: the velocity the footholds are placed for, low-passed with this time constant
                           # (s; 0: each NMPC step's measured velocity; docs/notes/lateral.md, session 24)
perception:
  terrain: map             # paper: blind (proprioception only). blind | map; map hands the agent the scenario's exact
                           # height map for footholds (see deviations: eval runs blind by default, run and tests map)
hocbf:
  d_th: 0.6                # paper V-A
  alpha1: 0.1              # paper V-A: alpha_1(s) = 0.1 s
  alpha2: 0.05             # paper V-A: alpha_2(s) = 0.05 s
  formulation: per_pair    # paper V-A (eq. 17): min, h = min(min_j h_ij, min_l h_il). Deviation: one psi_2 >= 0 per
                           # slot (see deviations); min stays runnable (--set hocbf.formulation=min, --preset paper)
  obstacle_range_m: 3.0    # paper: not given; obstacles whose surface is farther are left out of the NMPC
  neighbour_range_m: 10.0  # paper: not given; neighbours never predicted nearer are left out (HOCBF and LJ)
  max_obstacles: 8         # paper: not given; obstacle slots (Nmpc n_obstacles), the nearest in range fill them
  max_neighbours: 3        # paper: not given; neighbour slots for the paper's largest team (4 agents)
  obstacle_radius: true    # paper eq. 6: point obstacles (false). Deviation: h^{i,l} = ||g - o^l|| - d_th - r_l (cylinders)
  body_margin: true        # paper eq. 6: the COM distance (false). Deviation: a neighbour's d_th + what the bodies need (see deviations)
  body_half_length_m: 0.30 # ours: the A1 with its legs about the COM (collision geometry: 0.33 behind, 0.24 ahead + a swing)
  body_half_width_m: 0.16  # ours: feet and thighs 0.15 m either side of the COM
  body_clearance_m: 0.08   # ours: what the bodies keep beyond touching
  body_margin_rate_mps: 0.2  # ours: the body margin grows at most this fast (a robot turning on the spot near a
                           # neighbour raised its own margin 0.1 m in 0.1 s and fell, four agents seed 5)
consensus:
  w: 1.0e5                 # paper V-A: w = 1e9. Deviation (see deviations): 1e9 diverges on the SRB loop
  eps: 50.0                # paper V-A
  sigma: 0.85              # paper V-A (m)
  rho_lin_m: 0.85          # paper: none. Below sigma, U continues along its tangent (repulsion clipped to 24 eps/sigma);
                           # unclipped, two agents starting 0.62 m apart overshot to 1.10 m with 15 mm height RMS (clipped: 0.97 m, 2 mm)
  goal_fade_m: 1.0         # paper: none. The LJ weight fades linearly to 0 over the reference's last 1 m to the goal:
                           # in four_agents (goals 1.2 m apart, LJ equilibrium 0.95 m) the term outweighed tracking
                           # near the goals and drew the arrived robots into a cluster (agent 4 ended 1.85 m off its goal)
  while_standing: false    # paper: the LJ term always. Ours: not for a robot told to stand and standing on four feet:
                           # it cannot step toward the LJ well, only lean; a row of four standing 1.2 m apart leaned
                           # 15 cm into the pull over 1.5 s, tipped over its feet's edge and all four fell by 2.5 s
  yield_opposed: false     # paper: the LJ term between every pair. Ours, off until measured: no LJ term for a neighbour
                           # walking against the reference (docs/notes/lateral.md)
deadlock:                  # paper: none (agent/deadlock.py). The CBFs say how near, never which way round:
                           # in intersect both robots pressed sideways into each other at 0.6 m and fell (7.4 s)
  rule: right_hand         # right_hand: bend the reference tangentially, to the right of a neighbour, round an
                           # obstacle on the side already passed; none: the paper's DNMPC alone
  speed_mps: 0.25          # ours: tangential reference velocity at full weight (about half the walking speed)
  range_m: 1.3             # ours: COM distance to a neighbour where the bend starts (d_th + 0.7 m)
  obstacle_range_m: 0.9    # ours: distance to an obstacle's surface where it starts (planner paths keep d_th + margin)
  closing_mps: 0.2         # ours: the reference's approach speed at which the weight is full
  closing: relative        # ours: whose approach weighs a neighbour's bend: relative (the pair's), own, or
                           # own_after_plan (the pair's until the agent's plan ends); tried on the four-agent
                           # worlds, neither beats relative yet (docs/notes/reference.md, "Arrival in a crowd")
  still_mps: null          # ours: a neighbour slower than this is passed like an obstacle (null: all to the right)
  approach: true           # ours: a robot walking back to a standing reference (its plan ended or held short of the
                           # goal) is bent with its walk-back velocity (false: the reference's, zero). Team seed 4
                           # blind, four-agent corridor seeds 5, 7, 9 and two-agent seed 42 walk with it
                           # (docs/notes/reference.md; the sweeps with it: docs/notes/lateral.md)
  step_when_bent: true     # ours: a standing robot whose reference the rule bends (faster than 0.05 m/s) trots to
                           # follow it (false: it stands); standing, it leaned after the bent reference and tipped
                           # (four agents seed 19 with approach; docs/notes/reference.md)
  return_mps: 0.15         # ours: once clear, the offset returns at most this fast
  max_offset_m: 1.5
  obstacles: true
reference:                 # how the NMPC's reference follows the command (agent/command.py)
  max_lead_m: 0.25         # paper: none (null: never held). Deviation: the plan's clock / the command's anchor is held
                           # while the reference leads the robot by more than this along its path
  max_lead_yaw_rad: 0.35   # paper: none. Deviation: a velocity command's yaw anchor turned back beyond this lead
  approach_to_stand: false # ours: a walking robot's approach to a standing reference runs on to 0.25 ARRIVE_M, where
                           # its gait stops (false: to 0.5 ARRIVE_M; between the two it trots on the spot, where
                           # realtime runs lost robots). Off: realtime intersect 0 / 3 with it, 2 / 6 without
                           # (docs/notes/reference.md)
  held_still_s: null       # ours: a plan's clock held (max_lead_m) this long stands the horizon at the held point at rest,
                           # footholds a standing robot's, until it runs again (null: the horizon runs on at the plan's speed)
  held_still_block_m: null # ours, with held_still_s: only where a neighbour's or an obstacle's barrier ahead is within
                           # this of active (null: wherever the clock is held)
  held_footholds: false    # ours: while held and so blocked, the footholds take the robot's own velocity as the desired
                           # one (feet for the speed it has); false: the plan's velocity (needs held_still_block_m)
  arrive_stand_m: null     # ours: a robot whose command has ended stands where it arrived, within this of its goal and
                           # slower than 0.15 m/s (null: its reference stays at the goal; one hovering ~0.1 m short trots
                           # on the spot until the run ends: intersect, even in lockstep; off: four agents 4 / 6 with it
                           # where 6 / 6 without, an arrived robot standing in a crowd fell; docs/notes/reference.md)
wbc:
  rate_hz: 1000.0          # paper: 1 kHz
  hold_ticks: 1            # paper: a QP every tick. 2: a 500 Hz WBC, its torques held for two ticks (realtime on
                           # a small CPU; a deviation to declare: --set wbc.hold_ticks=2 --set deviations.wbc.hold_ticks=...)
  kp_pos: [100.0, 100.0, 150.0]   # paper: not given
  kd_pos: [20.0, 20.0, 25.0]
  kp_ori: [150.0, 150.0, 100.0]
  kd_ori: [20.0, 20.0, 15.0]
  kp_swing: 400.0
  kd_swing: 40.0
  w_trunk: 10.0
  w_swing: 10.0
  swing_accel_max_mps2: null # ours: the swing feet's commanded acceleration bounded to this norm (null: unbounded)
  w_grf: 1.0e-3
  w_reg: 1.0e-6            # paper: not given; ||dv||^2 regularisation
  w_contact_relaxed: 1.0e3 # paper: not given; stance feet as a task when the full QP is infeasible
  qp_eps_abs: 1.0e-4       # ProxSuite absolute tolerance (N, m/s^2): one iteration per tick when warm
  qp_max_iter: 100
  qp_max_iter_in: 1500     # ours: inner iterations per outer one, ProxSuite's default made explicit (normal ticks
                           # take <= 20 in all; 200 bounds an absurd tick to ~0.1 s but binds while a robot falls,
                           # which moves those episodes' last steps: lower it where that is wanted)
  qp_time_budget_ms: null  # ours: off. A full QP that failed after this long gets no relaxed retry (counted
                           # fallback): for realtime deployments; in lockstep a wall-clock decision would make the
                           # run depend on the machine's load (wbc_cbf seed 5 fell 0.2 s earlier under load with 20)
simulator:
  engine: mujoco           # paper: RaiSim. Deviation that cannot be switched: the sim-host runs MuJoCo only
# The paper's V-C comparison baselines (quadflock run --controller euclid_lip | wbc_cbf). The
# paper gives none of their parameters (nor does it say how Basit_ASME's LIP DNMPC was weighted):
# every value below is ours, chosen for good tracking on the flat 10 m walk, not to make them fail.
baselines:
  euclid_lip:              # DNMPC on the LIP (COM xy, constant height), ||p_i - p_j|| >= d_th and ||p_i - o_l|| >= d_th + r_l over the horizon
    horizon: 10            # paper: not given for the LIP; the SRB NMPC's N = 10 at Ts = 10 ms
    q_p: [1.0e3, 1.0e3]    # paper: not given; COM xy
    q_v: [1.0e2, 1.0e2]    # paper: not given; COM xy velocity
    p_scale: 10.0          # paper: not given; terminal P = p_scale Q
    r_acc: 1.0             # paper: not given; COM acceleration g/h (p - p_cop)
    r_lambda: 1.0e-2       # paper: not given; COP weights over the stance feet (an even split where free)
    ipopt_max_iter: 20     # paper: not given (Basit_ASME ran at 5.5 Hz); warm-started IPOPT
    ipopt_tol: 1.0e-6
  wbc_cbf:                 # SRB NMPC without CBFs (consensus on), first-order CBF on COM distances in the WBC QP
    gamma: 2.5             # paper: not given; 1/s, dh/dt >= -gamma h
    lookahead_s: 0.1       # paper: not given; the row bounds the COM velocity v + a T (ECBF k1 = 1/T = 10, k0 = gamma/T = 25: a double pole at -5)
    max_obstacles: 8       # paper: not given; obstacle rows in the QP (the nearest in range)
    obstacle_range_m: 3.0  # paper: not given; as hocbf.obstacle_range_m
