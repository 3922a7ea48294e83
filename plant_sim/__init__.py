"""plant_sim: the nonlinear delta-tricycle plant, its sensors and brake unit, as a CAN node.

The paper's controller model is the linear 2-DOF bicycle; this plant plays the role
CarSim played in the paper, so that closed-loop results are not circular:

- :mod:`.params`          vehicle files (``vehicles/*.toml``): ``load_vehicle(path)``
- :mod:`.tire`            Magic Formula, combined slip, Table I stiffness at static load
- :mod:`.vertical_loads`  load transfer through the delta geometry, roll about the tipping axis
- :mod:`.dynamics`        ``derivatives(state, inputs, params)`` (pure), contact events
- :mod:`.brakes`          380 N/bar actuator as wheel torque; dead time, lag, rate, limit
- :mod:`.driver`          constant throttle; pure-pursuit driver for ISO 3888-1
- :mod:`.sensors`         noise, bias, DBC quantisation, seeded
- :mod:`.integrator`      fixed-step RK4
- :mod:`.fast_step`       the plant's hot path: RK4 + contact events, bit-for-bit the reference, ~1.4x faster
- :mod:`.maneuvers`       ``make_maneuver(name, amplitude_deg, speed, duration)``
- :mod:`.simulation`      ``Plant(vehicle, maneuver, seed)``: step, brake demand, truth
- :mod:`.brake_unit`      the brake node: BrakeCmd in (E2E-checked), BrakeStatus out, 100 ms release
- :mod:`.node`            ``PlantNode`` (publish / receive / advance) and ``run_plant``
- :mod:`.cli`             ``trike plant``

What the plant does not model (on purpose or not yet): suspension kinematics (only a
second-order load-transfer compliance), the CoG's lateral shift relative to the
contacts during roll in the planar equations, tyre relaxation length, reversing,
front-wheel lift, road grade and camber.
"""
import dbc  # noqa: F401  (first, before python-can: see dbc/mf4_support.py)
