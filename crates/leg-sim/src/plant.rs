//! The physics of the leg in rapier2d: applied torques in, true state out.
//!
//! # Model
//! World frame: `x` horizontal (forward), `y` vertical up (the project's `z`); the ground surface
//! is the line `y = 0`. One rapier *multibody* (reduced coordinates) holds the chain
//! `guide (fixed) -> prismatic (vertical, passive) -> base -> revolute hip -> thigh -> revolute
//! knee -> calf`; its generalized coordinates are `(z, q1, q2)` exactly: `z` is the height of the
//! hip axis above the ground surface, `q1`, `q2` the project's joint angles (rapier's
//! counter-clockwise angle equals `q1` because the thigh hangs along `-y` at `q1 = 0`).
//!
//! - Mass properties are set explicitly from [`leg_model::Robot`] (base: `base_mass +
//!   extra_base_mass`; links: mass, centre of mass on the link axis, inertia about it).
//! - The motors' reflected rotor inertia `rotor_inertia * gear_ratio^2` is the multibody joint
//!   *armature* of each revolute joint (exact for both joints, unlike adding it to link inertia).
//! - The revolute joints have the robot's joint limits (rigid rapier limit constraints): a leg
//!   whose knee cannot hold a deep crouch at the torque limit folds onto the knee stop instead of
//!   through itself.
//! - Joint damping is zero unless `hip_viscous` / `knee_viscous` is set: viscous friction is the
//!   multibody's per-joint damping (`-c dq`, integrated by rapier).
//! - Coulomb friction (`hip_coulomb`, `knee_coulomb`, and `guide_friction` on the prismatic
//!   joint) is rapier's per-DoF dry friction (MuJoCo's `frictionloss`): a velocity constraint whose
//!   impulse is bounded by `friction * dt`. It is a proper stick-slip model: a joint sticks while
//!   the other torques on it are below the friction level, and slides against `friction` otherwise.
//! - The only collider is the foot ball (radius `foot_radius`, centred at the calf tip) against a
//!   fixed ground cuboid; both have the friction coefficient `foot_friction`. The ball rolls: its
//!   contact point moves by `radius * calf rotation`.
//! - `thermal_tau`, `thermal_gain`: the motors' thermal torque-constant drift
//!   ([`crate::thermal`]), a factor on the commanded torques before `torque_scale`.
//! - `knee_backlash > 0` adds a fourth DoF: a motor rotor on the thigh, coaxial with the knee,
//!   carrying the knee armature. The motor torque acts on the rotor; the rotor drives the calf
//!   through a stiff spring-damper that transmits nothing inside the dead band `|theta_rotor -
//!   q2| < backlash / 2`. The coupling is explicit (computed at the start of each step), so its
//!   stiffness and damping follow from the smaller inertia it connects (`I` = min of the knee
//!   armature and the calf about the knee) and the time step: `k = 0.1 I / dt^2`, `c = sqrt(k
//!   I)` (about 530 N m/rad and 1.7 N m s/rad for the seed robot at 1 ms). `q2` stays the
//!   load-side (calf) angle; in stance the knee load keeps one sign, the gap stays closed and
//!   the backlash shows only where the knee torque reverses (flight, landings).
//!
//! - [`Plant::lifted`] holds the carriage on a stop (the guide coordinate limited to one height)
//!   with the foot in the air at every joint angle: the leg lifted for joint identification.
//!
//! # Solver
//! Time step = the robot's control period (1 ms), 2 internal substeps
//! ([`PlantConfig::solver_iterations`]), contact recycling off (recycling puts noise on the contact
//! impulses), one stabilization iteration (the stance GRF follows the rigid model more loosely
//! without it), no continuous collision detection (the foot cannot tunnel through the thick
//! ground in a step; the rows are the same without it). Measured by the crate's tests: static
//! GRF within 0.01 % of the weight, foot sink well under 1 mm.
//!
//! Contact stiffness: rapier's contacts are soft constraints (a spring of natural frequency `f`
//! and damping ratio 10); under load the ball settles into the ground by a depth that falls as
//! `1/f^2`. With rapier's default for contacts on a fixed body (60 Hz) the authors' 2 kg leg sinks
//! 5.6 mm; the contact point then sits off the rigid-body geometry, and the torque-to-GRF
//! relation in stance is off by about 0.06 N against the rigid model (and the authors' RaiSim
//! data, which match it to 2e-5 N). [`PlantConfig::contact_frequency`] = 1000 Hz makes the sink
//! 0.02 mm and the rigid-model residual about 2e-4 N.
//!
//! # Readings
//! After each step: joint coordinates from the multibody joints, rates from the multibody's
//! generalized velocity (link body velocities are one substep stale), and the GRF on the foot
//! from the foot–ground contact impulses of that step divided by `dt` (normal and friction, both
//! world components). Rigid contact: a landing spike is the landing impulse over one step.

use crate::thermal::Thermal;
use leg_model::{Robot, kinematics};
use rapier2d::math::{Real, Vector};
use rapier2d::prelude::*;

use crate::error::SimError;

/// Height of the foot above the ground when lifted ([`Plant::lifted`]) with the leg straight, m.
pub const LIFT_CLEARANCE: f64 = 0.05;

/// Solver settings of the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantConfig {
    /// rapier's `num_solver_iterations` (internal substeps per step), >= 1.
    pub solver_iterations: usize,
    /// Natural frequency of the foot–ground contact constraint, Hz (> 0; rapier's
    /// `static_contact_softness`, damping ratio kept at rapier's 10). See the module docs.
    pub contact_frequency: f64,
}

/// Default [`PlantConfig::contact_frequency`], Hz.
pub const CONTACT_FREQUENCY: f64 = 1000.0;

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            solver_iterations: 2,
            contact_frequency: CONTACT_FREQUENCY,
        }
    }
}

/// The true physical state after a step (before any sensor effect).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PlantState {
    /// Simulated time, s.
    pub t: f64,
    /// Joint angles `[q1, q2]`, rad.
    pub q: [f64; 2],
    /// Joint rates `[dq1, dq2]`, rad/s.
    pub dq: [f64; 2],
    /// Height of the hip axis (base) above the ground surface, m.
    pub z: f64,
    /// Vertical base velocity, m/s.
    pub dz: f64,
    /// Ground reaction force on the foot over the last step `[fx, fz]`, N (`fz` up).
    pub grf: [f64; 2],
    /// True when the foot carried a contact impulse in the last step.
    pub contact: bool,
}

/// Stiffness and damping of the backlash coupling.
#[derive(Debug, Clone, Copy)]
struct Backlash {
    half_gap: f64,
    stiffness: f64,
    damping: f64,
}

/// One leg's bodies, colliders and state in a rapier world (the world holds the ground).
#[derive(Debug, Clone)]
struct Leg {
    guide: RigidBodyHandle,
    base: RigidBodyHandle,
    thigh: RigidBodyHandle,
    calf: RigidBodyHandle,
    rotor: Option<RigidBodyHandle>,
    foot_collider: ColliderHandle,
    torque_scale: f64,
    thermal: Thermal,
    backlash: Option<Backlash>,
    steps: u64,
    state: PlantState,
}

/// The leg in rapier2d. See the module documentation for the model.
pub struct Plant {
    world: PhysicsWorld,
    ground_collider: ColliderHandle,
    leg: Leg,
    dt: f64,
}

impl std::fmt::Debug for Plant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Plant")
            .field("dt", &self.dt)
            .field("state", &self.leg.state)
            .finish_non_exhaustive()
    }
}

/// Collision group of the ground (it touches feet only).
const GROUND_GROUP: Group = Group::GROUP_1;
/// Collision group of the feet (they touch the ground only, never each other).
const FOOT_GROUP: Group = Group::GROUP_2;

fn r(x: f64) -> Real {
    x as Real
}

impl Plant {
    /// Build the plant for `robot` (its effects included) standing still with the hip `h0` m above
    /// the foot centre and the foot just touching the ground (joint angles from
    /// [`kinematics::inverse`], forward kinematics run before the first step).
    pub fn new(robot: &Robot, h0: f64) -> Result<Self, SimError> {
        Self::with_config(robot, h0, PlantConfig::default())
    }

    /// As [`Plant::new`] with explicit solver settings.
    pub fn with_config(robot: &Robot, h0: f64, config: PlantConfig) -> Result<Self, SimError> {
        let q0 = kinematics::inverse(robot, h0)?;
        Self::build(robot, h0 + robot.foot_radius, q0, config, false)
    }

    /// Build the plant *lifted*: the carriage held on a stop with the hip [`LIFT_CLEARANCE`] m
    /// higher than the straight leg reaches (`z = l1 + l2 + foot_radius + LIFT_CLEARANCE`), so
    /// the foot never touches the ground, and the joints at `q0` (rad), at rest. The guide's
    /// coordinate is held by a rigid limit constraint at that height; everything else (joints,
    /// friction, armature, torque scale, backlash) is as in stance.
    pub fn lifted(robot: &Robot, q0: [f64; 2], config: PlantConfig) -> Result<Self, SimError> {
        if !q0.iter().all(|q| q.is_finite()) {
            return Err(SimError::Parameter {
                name: "q0",
                reason: "joint angles must be finite".into(),
            });
        }
        let z0 = robot.reach() + robot.foot_radius + LIFT_CLEARANCE;
        Self::build(robot, z0, q0, config, true)
    }

    /// The plant with the hip at height `z0` (m above the ground), joints at `q0`; `held`
    /// fixes the guide at `z0`.
    fn build(
        robot: &Robot,
        z0: f64,
        q0: [f64; 2],
        config: PlantConfig,
        held: bool,
    ) -> Result<Self, SimError> {
        let (mut world, ground_collider) = new_world(robot, config)?;
        let leg = Leg::build(&mut world, robot, z0, q0, held)?;
        Ok(Self {
            world,
            ground_collider,
            leg,
            dt: robot.control_period,
        })
    }

    /// Apply `tau_commanded` (N m at hip and knee, before `torque_scale`) for one control period
    /// and return the state at its end.
    pub fn step(&mut self, tau_commanded: [f64; 2]) -> PlantState {
        self.leg.apply(&mut self.world, tau_commanded);
        self.world.step();
        self.leg
            .finish_step(&self.world, self.ground_collider, self.dt)
    }

    /// The state after the last step (or the initial state).
    pub fn state(&self) -> PlantState {
        self.leg.state
    }

    /// Height of the foot centre above the ground surface, m (negative when the ball sinks in by
    /// more than its radius would allow: penetration is `radius - foot_height`).
    pub fn foot_height(&self) -> f64 {
        self.leg.foot_height(&self.world)
    }

    /// The control period (rapier time step), s.
    pub fn dt(&self) -> f64 {
        self.dt
    }
}

/// A rapier world with the solver settings of the module docs, the robot's gravity and time
/// step, and the ground (returned with it); no leg yet.
fn new_world(
    robot: &Robot,
    config: PlantConfig,
) -> Result<(PhysicsWorld, ColliderHandle), SimError> {
    robot.effects.validate()?;
    if config.solver_iterations == 0 {
        return Err(SimError::Parameter {
            name: "solver_iterations",
            reason: "must be at least 1".into(),
        });
    }
    let dt = robot.control_period;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(SimError::Parameter {
            name: "control_period",
            reason: "must be positive".into(),
        });
    }
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, -r(robot.gravity));
    let p = &mut world.integration_parameters;
    p.dt = r(dt);
    p.num_solver_iterations = config.solver_iterations;
    p.num_internal_stabilization_iterations = 1;
    p.contact_recycling = false;
    // No continuous collision detection: the foot moves far less than its radius in a step and
    // the ground is a thick box, so nothing can tunnel (the sweep tests only cost time).
    p.max_ccd_substeps = 0;
    if !(config.contact_frequency.is_finite() && config.contact_frequency > 0.0) {
        return Err(SimError::Parameter {
            name: "contact_frequency",
            reason: "must be a positive frequency in Hz".into(),
        });
    }
    // The ground is a fixed body: its contacts use the static softness.
    p.static_contact_softness.natural_frequency = r(config.contact_frequency);
    p.contact_softness.natural_frequency = r(config.contact_frequency);

    // Ground: fixed cuboid with its top face on y = 0. Its own body, so that it is not part of
    // the multibody (contacts inside one multibody are filtered out).
    let (_, ground_collider) = world.insert(
        RigidBodyBuilder::fixed(),
        ColliderBuilder::cuboid(50.0, 0.5)
            .translation(Vector::new(0.0, -0.5))
            .friction(r(robot.foot_friction))
            .collision_groups(InteractionGroups::new(
                GROUND_GROUP,
                FOOT_GROUP,
                InteractionTestMode::And,
            )),
    );
    Ok((world, ground_collider))
}

impl Leg {
    /// Insert the leg into `world` (made by [`new_world`] for the same robot) with the hip at
    /// height `z0` (m above the ground), joints at `q0`; `held` fixes the guide at `z0`.
    fn build(
        world: &mut PhysicsWorld,
        robot: &Robot,
        z0: f64,
        q0: [f64; 2],
        held: bool,
    ) -> Result<Self, SimError> {
        let dt = robot.control_period;
        let fx = &robot.effects;
        let guide = world.insert_body(RigidBodyBuilder::fixed());

        let dynamic = |mass: f64, com_y: f64, inertia: f64| {
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(0.0, r(z0)))
                .can_sleep(false)
                .additional_mass_properties(MassProperties::new(
                    Vector::new(0.0, r(com_y)),
                    r(mass),
                    r(inertia),
                ))
        };
        let base_mass = robot.base_mass + fx.extra_base_mass;
        let base = world.insert_body(dynamic(base_mass, 0.0, 1e-3));
        let thigh = world.insert_body(dynamic(
            robot.thigh.mass,
            -robot.thigh.com,
            robot.thigh.inertia,
        ));
        let calf = world.insert_body(dynamic(
            robot.calf.mass,
            -robot.calf.com,
            robot.calf.inertia,
        ));
        let foot_collider = world.insert_collider(
            ColliderBuilder::ball(r(robot.foot_radius))
                .translation(Vector::new(0.0, -r(robot.calf.length)))
                .density(0.0)
                .friction(r(robot.foot_friction))
                .collision_groups(InteractionGroups::new(
                    FOOT_GROUP,
                    GROUND_GROUP,
                    InteractionTestMode::And,
                )),
            Some(calf),
        );

        let knee_anchor = Vector::new(0.0, -r(robot.thigh.length));
        let mb = &mut world.multibody_joints;
        let bodies = &mut world.bodies;
        let mut guide_joint = PrismaticJointBuilder::new(Vector::Y);
        if held {
            guide_joint = guide_joint.limits([r(z0), r(z0)]);
        }
        mb.insert(guide, base, guide_joint, true)
            .ok_or(SimError::Build("guide joint"))?;
        let mut hip = RevoluteJointBuilder::new();
        if robot.hip.upper - robot.hip.lower < 2.0 * std::f64::consts::PI - 1e-9 {
            // A full-turn range (the seed robot's +-180 deg) needs no limit constraint.
            hip = hip.limits([r(robot.hip.lower), r(robot.hip.upper)]);
        }
        mb.insert(base, thigh, hip, true)
            .ok_or(SimError::Build("hip joint"))?;
        let knee = RevoluteJointBuilder::new()
            .local_anchor1(knee_anchor)
            .limits([r(robot.knee.lower), r(robot.knee.upper)]);
        mb.insert(thigh, calf, knee, true)
            .ok_or(SimError::Build("knee joint"))?;
        let (rotor, backlash) = if fx.knee_backlash > 0.0 {
            // A nearly massless rotor body; its inertia is the knee armature on its joint.
            let rotor = bodies.insert(
                RigidBodyBuilder::dynamic()
                    .translation(Vector::new(0.0, r(z0 - robot.thigh.length)))
                    .can_sleep(false)
                    .additional_mass_properties(MassProperties::new(Vector::ZERO, 1e-6, 1e-9)),
            );
            let joint = RevoluteJointBuilder::new().local_anchor1(knee_anchor);
            mb.insert(thigh, rotor, joint, true)
                .ok_or(SimError::Build("knee rotor joint"))?;
            // Explicit coupling: keep omega dt and c dt / I at about 0.3 for the smaller of the
            // two inertias it connects (rotor armature, calf about the knee).
            let calf_about_knee =
                robot.calf.inertia + robot.calf.mass * robot.calf.com * robot.calf.com;
            let inertia = robot.knee.armature().min(calf_about_knee).max(1e-6);
            let stiffness = 0.1 * inertia / (dt * dt);
            let damping = (stiffness * inertia).sqrt();
            let b = Backlash {
                half_gap: 0.5 * fx.knee_backlash,
                stiffness,
                damping,
            };
            (Some(rotor), Some(b))
        } else {
            (None, None)
        };

        let mut leg = Self {
            guide,
            base,
            thigh,
            calf,
            rotor,
            foot_collider,
            torque_scale: fx.torque_scale,
            thermal: Thermal::new(fx, dt),
            backlash,
            steps: 0,
            state: PlantState::default(),
        };
        let hip_arm = robot.hip.armature();
        let knee_arm = robot.knee.armature();
        let has_rotor = leg.rotor.is_some();
        // The first forward kinematics turns the root (inserted as a free joint) into a fixed one.
        leg.forward_kinematics(world)?;
        let mbody = leg.multibody_mut(world)?;
        let n = mbody.ndofs();
        if n != if has_rotor { 4 } else { 3 } {
            return Err(SimError::Build("unexpected number of degrees of freedom"));
        }
        mbody.damping_mut().fill(0.0);
        mbody.damping_mut()[1] = r(fx.hip_viscous);
        mbody.damping_mut()[2] = r(fx.knee_viscous);
        mbody.armature_mut().fill(0.0);
        mbody.armature_mut()[1] = r(hip_arm);
        mbody.armature_mut()[if has_rotor { 3 } else { 2 }] = r(knee_arm);
        mbody.frictions_mut().fill(0.0);
        mbody.frictions_mut()[0] = r(fx.guide_friction);
        mbody.frictions_mut()[1] = r(fx.hip_coulomb);
        mbody.frictions_mut()[2] = r(fx.knee_coulomb);
        // Joint coordinates start at zero where the bodies were placed: move them to (z0, q0).
        let mut disp = vec![r(z0), r(q0[0]), r(q0[1])];
        if has_rotor {
            disp.push(r(q0[1]));
        }
        mbody.apply_displacements(&disp);
        leg.forward_kinematics(world)?;
        leg.state = leg.read_state(world, dt, [0.0, 0.0], false);
        Ok(leg)
    }

    /// Remove the leg's bodies, joints and colliders from `world`.
    fn remove(&self, world: &mut PhysicsWorld) {
        // Children first, so that no multibody is left rooted at a removed link.
        for h in [
            self.rotor,
            Some(self.calf),
            Some(self.thigh),
            Some(self.base),
            Some(self.guide),
        ]
        .into_iter()
        .flatten()
        {
            world.remove_body(h);
        }
    }

    fn multibody_mut<'w>(
        &self,
        world: &'w mut PhysicsWorld,
    ) -> Result<&'w mut Multibody, SimError> {
        let link = world
            .multibody_joints
            .rigid_body_link(self.base)
            .copied()
            .ok_or(SimError::Build("base is not in a multibody"))?;
        world
            .multibody_joints
            .get_multibody_mut(link.multibody)
            .ok_or(SimError::Build("multibody missing"))
    }

    fn multibody<'w>(&self, world: &'w PhysicsWorld) -> Option<&'w Multibody> {
        let link = world.multibody_joints.rigid_body_link(self.base)?;
        world.multibody_joints.get_multibody(link.multibody)
    }

    fn forward_kinematics(&self, world: &mut PhysicsWorld) -> Result<(), SimError> {
        let link = world
            .multibody_joints
            .rigid_body_link(self.base)
            .copied()
            .ok_or(SimError::Build("base is not in a multibody"))?;
        let mb = world
            .multibody_joints
            .get_multibody_mut(link.multibody)
            .ok_or(SimError::Build("multibody missing"))?;
        mb.forward_kinematics(&world.bodies, false);
        mb.update_rigid_bodies(&mut world.bodies, true);
        Ok(())
    }

    /// Generalized coordinates and velocities `(z, q1, q2[, rotor])`.
    fn generalized(&self, world: &PhysicsWorld) -> ([f64; 4], [f64; 4]) {
        let mut q = [0.0; 4];
        let mut v = [0.0; 4];
        let Some(mb) = self.multibody(world) else {
            return (q, v);
        };
        let vel = mb.generalized_velocity();
        for (i, link) in mb.links().skip(1).take(4).enumerate() {
            let c = link.joint().coords();
            // Prismatic: first translational coordinate; revolute: the angle.
            q[i] = if i == 0 { c[0] as f64 } else { c[2] as f64 };
        }
        for (i, x) in vel.iter().take(4).enumerate() {
            v[i] = *x as f64;
        }
        (q, v)
    }

    fn read_state(
        &self,
        world: &PhysicsWorld,
        dt: f64,
        grf: [f64; 2],
        contact: bool,
    ) -> PlantState {
        let (q, v) = self.generalized(world);
        PlantState {
            t: self.steps as f64 * dt,
            q: [q[1], q[2]],
            dq: [v[1], v[2]],
            z: q[0],
            dz: v[0],
            grf,
            contact,
        }
    }

    /// Force on the foot from the ground over the last step, N, and whether there was contact.
    fn foot_force(
        &self,
        world: &PhysicsWorld,
        ground: ColliderHandle,
        dt: f64,
    ) -> ([f64; 2], bool) {
        let Some(pair) = world.narrow_phase.contact_pair(ground, self.foot_collider) else {
            return ([0.0, 0.0], false);
        };
        // Impulses act on collider1 along -normal... sign fixed by which collider the foot is.
        let sign: f64 = if pair.collider2 == self.foot_collider {
            1.0
        } else {
            -1.0
        };
        let mut f = [0.0f64; 2];
        let mut any = false;
        for m in pair.solver_manifolds() {
            let n = m.data.normal;
            let t = Vector::new(-n.y, n.x);
            for pt in &m.points {
                let jn = pt.data.impulse as f64;
                let jt = pt.data.tangent_impulse[0] as f64;
                if jn > 0.0 {
                    any = true;
                }
                f[0] += jn * n.x as f64 + jt * t.x as f64;
                f[1] += jn * n.y as f64 + jt * t.y as f64;
            }
        }
        let inv_dt = 1.0 / dt;
        ([sign * f[0] * inv_dt, sign * f[1] * inv_dt], any)
    }

    /// Set the body torques of `tau_commanded` (N m at hip and knee, before `torque_scale` and
    /// the thermal drift, [`crate::thermal`], whose state advances one control period) for the
    /// next world step.
    fn apply(&mut self, world: &mut PhysicsWorld, tau_commanded: [f64; 2]) {
        let s = self.torque_scale;
        let k = self.thermal.step(tau_commanded);
        let tau1 = s * k[0] * tau_commanded[0];
        let tau2 = s * k[1] * tau_commanded[1];
        // Joint torques as equal and opposite body torques on child and parent.
        let mut thigh_t = tau1;
        let calf_t;
        let mut rotor_t = 0.0;
        match (self.rotor, self.backlash) {
            (Some(_), Some(b)) => {
                let (q, v) = self.generalized(world);
                let gap = q[3] - q[2];
                let dead = if gap > b.half_gap {
                    gap - b.half_gap
                } else if gap < -b.half_gap {
                    gap + b.half_gap
                } else {
                    0.0
                };
                let coupling = if dead != 0.0 {
                    b.stiffness * dead + b.damping * (v[3] - v[2])
                } else {
                    0.0
                };
                rotor_t = tau2 - coupling;
                calf_t = coupling;
                thigh_t -= tau2;
            }
            _ => {
                calf_t = tau2;
                thigh_t -= tau2;
            }
        }
        let set = |world: &mut PhysicsWorld, h: RigidBodyHandle, t: f64| {
            if let Some(rb) = world.bodies.get_mut(h) {
                rb.reset_torques(false);
                rb.add_torque(t as Real, false);
            }
        };
        set(world, self.base, -tau1);
        set(world, self.thigh, thigh_t);
        set(world, self.calf, calf_t);
        if let Some(rotor) = self.rotor {
            set(world, rotor, rotor_t);
        }
    }

    /// Read the state after a world step (the torques of [`Leg::apply`] acted over it).
    fn finish_step(&mut self, world: &PhysicsWorld, ground: ColliderHandle, dt: f64) -> PlantState {
        self.steps += 1;
        let (grf, contact) = self.foot_force(world, ground, dt);
        self.state = self.read_state(world, dt, grf, contact);
        self.state
    }

    fn foot_height(&self, world: &PhysicsWorld) -> f64 {
        world
            .colliders
            .get(self.foot_collider)
            .map(|c| c.translation().y as f64)
            .unwrap_or(f64::NAN)
    }
}

/// Many independent legs of one robot in one rapier world, stepped by one pipeline step: the
/// pipeline's per-step work (broad and narrow phase, islands, solver set-up) is shared by all
/// of them, the way vectorised simulators batch environments. The feet touch the ground only
/// (collision groups), never each other, and no leg carries any force to another, so each
/// leg's state is the one a [`Plant`] of its own computes (`batch_matches_single_plants` in the
/// crate's tests checks this bit for bit). Legs are held in slots that can be filled and
/// emptied between steps.
pub struct PlantBatch {
    world: PhysicsWorld,
    ground_collider: ColliderHandle,
    robot: Robot,
    slots: Vec<Option<Leg>>,
    dt: f64,
}

impl std::fmt::Debug for PlantBatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantBatch")
            .field("dt", &self.dt)
            .field("slots", &self.slots.len())
            .finish_non_exhaustive()
    }
}

impl PlantBatch {
    /// An empty world for legs of `robot` (its effects included) with `slots` slots.
    pub fn new(robot: &Robot, config: PlantConfig, slots: usize) -> Result<Self, SimError> {
        let (world, ground_collider) = new_world(robot, config)?;
        Ok(Self {
            world,
            ground_collider,
            robot: robot.clone(),
            slots: (0..slots).map(|_| None).collect(),
            dt: robot.control_period,
        })
    }

    /// Number of slots.
    pub fn slots(&self) -> usize {
        self.slots.len()
    }

    /// Put a leg standing still at hip height `h0` (m above the foot centre) into slot `slot`
    /// (an occupied slot's leg is removed first), as [`Plant::new`] builds it.
    pub fn insert(&mut self, slot: usize, h0: f64) -> Result<PlantState, SimError> {
        self.remove(slot);
        let q0 = kinematics::inverse(&self.robot, h0)?;
        let leg = Leg::build(
            &mut self.world,
            &self.robot,
            h0 + self.robot.foot_radius,
            q0,
            false,
        )?;
        let state = leg.state;
        let s = self.slots.get_mut(slot).ok_or(SimError::Parameter {
            name: "slot",
            reason: format!("slot {slot} out of range"),
        })?;
        *s = Some(leg);
        Ok(state)
    }

    /// Empty slot `slot` (no-op when it is empty or out of range).
    pub fn remove(&mut self, slot: usize) {
        if let Some(leg) = self.slots.get_mut(slot).and_then(Option::take) {
            leg.remove(&mut self.world);
        }
    }

    /// Set the commanded torques (N m, before `torque_scale`) of the leg in `slot` for the next
    /// [`PlantBatch::step`] (no-op for an empty slot).
    pub fn set_torque(&mut self, slot: usize, tau_commanded: [f64; 2]) {
        if let Some(Some(leg)) = self.slots.get_mut(slot) {
            leg.apply(&mut self.world, tau_commanded);
        }
    }

    /// Advance every leg one control period under the torques set since the last step.
    pub fn step(&mut self) {
        self.world.step();
        for leg in self.slots.iter_mut().flatten() {
            leg.finish_step(&self.world, self.ground_collider, self.dt);
        }
    }

    /// The state of the leg in `slot` after the last step (None for an empty slot).
    pub fn state(&self, slot: usize) -> Option<PlantState> {
        self.slots.get(slot)?.as_ref().map(|l| l.state)
    }
}
