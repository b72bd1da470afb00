//! The scene's entities over time: where each one is, which way it faces, what it is doing.
//! Everything is a pure function of the scenario and the time, so the renderer and the
//! ground truth see exactly the same world.

use crate::scenario::{ClassSpec, EntitySpec, LoadedScenario};
use crate::skeleton::{self, Pose};

/// Physical size of each kind of entity: length (along its heading), width, height, metres.
pub fn dimensions(class: &str) -> [f64; 3] {
    match class {
        "worker" => [0.5, 0.6, 1.75],
        "excavator" => [5.5, 3.0, 3.1],
        "wheel loader" => [7.0, 2.6, 3.3],
        "truck" => [8.0, 2.5, 3.2],
        "robot" => [1.0, 0.8, 0.9],
        "footing" => [2.89, 2.89, 0.1],
        _ => [1.0, 1.0, 1.0],
    }
}

#[derive(Debug, Clone)]
pub struct Entity {
    pub spec: EntitySpec,
    pub class: ClassSpec,
    /// Time at which each waypoint is reached (including pauses).
    schedule: Vec<(f64, f64)>,
}

/// An entity at one instant.
#[derive(Debug, Clone)]
pub struct State {
    pub id: u32,
    pub class: String,
    pub kind: String,
    pub position: [f64; 2],
    /// Radians, counter-clockwise from +x.
    pub heading: f64,
    pub speed: f64,
    /// Excavator arm slew, radians relative to the heading.
    pub slew: f64,
    /// Workers: 17 joints in world coordinates (metres).
    pub joints: Option<Pose>,
    /// Robot arms: shoulder, elbow and tool points in world coordinates, and the tool speed.
    pub arm: Option<ArmState>,
}

#[derive(Debug, Clone)]
pub struct ArmState {
    pub points: [[f64; 3]; 3],
    pub tool_speed: f64,
    pub moving_mass_kg: f64,
    pub payload_kg: f64,
}

impl Entity {
    fn new(spec: EntitySpec, class: ClassSpec) -> Self {
        let mut schedule = Vec::with_capacity(spec.path_m.len());
        let mut t = spec.start_s;
        for (i, p) in spec.path_m.iter().enumerate() {
            if i > 0 {
                let q = spec.path_m[i - 1];
                t += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
                    / spec.speed_m_s.max(1e-9);
            }
            let pause: f64 = spec
                .pauses
                .iter()
                .filter(|(k, _)| *k == i)
                .map(|(_, d)| d)
                .sum();
            schedule.push((t, t + pause));
            t += pause;
        }
        Entity {
            spec,
            class,
            schedule,
        }
    }

    pub fn present(&self, t: f64) -> bool {
        t >= self.spec.start_s && self.spec.end_s.is_none_or(|end| t < end)
    }

    /// Position, heading and speed at `t` (before the start it waits at the first point).
    fn motion(&self, t: f64) -> ([f64; 2], f64, f64) {
        let path = &self.spec.path_m;
        let still_heading = self.spec.heading_deg.to_radians();
        if path.len() == 1 {
            return (path[0], still_heading, 0.0);
        }
        let seg_heading =
            |i: usize| (path[i + 1][1] - path[i][1]).atan2(path[i + 1][0] - path[i][0]);
        for i in 0..path.len() - 1 {
            let (arrive, leave) = self.schedule[i];
            let next_arrive = self.schedule[i + 1].0;
            if t < arrive {
                return (path[i], seg_heading(i), 0.0);
            }
            if t <= leave {
                return (path[i], seg_heading(i), 0.0);
            }
            if t < next_arrive {
                let f = (t - leave) / (next_arrive - leave);
                let p = [
                    path[i][0] + f * (path[i + 1][0] - path[i][0]),
                    path[i][1] + f * (path[i + 1][1] - path[i][1]),
                ];
                return (p, seg_heading(i), self.spec.speed_m_s);
            }
        }
        let last = path.len() - 1;
        (path[last], seg_heading(last - 1), 0.0)
    }

    pub fn state(&self, t: f64) -> State {
        let (position, heading, speed) = self.motion(t);
        let local_t = (t - self.spec.start_s).max(0.0);
        let slew = if self.spec.slew_deg_s != 0.0 {
            // Swing back and forth through 120 degrees.
            let amp = 60f64.to_radians();
            let period = 4.0 * amp / self.spec.slew_deg_s.to_radians().abs();
            amp * (std::f64::consts::TAU * local_t / period).sin()
        } else {
            0.0
        };
        let joints = (self.class.kind == "worker").then(|| {
            let action = match self.spec.action.as_str() {
                "" if speed > 0.0 => "walk",
                "" => "stand",
                a if a == "walk" && speed == 0.0 => "stand",
                a => a,
            };
            place_pose(&skeleton::pose_at(action, local_t), position, heading)
        });
        let arm = self
            .spec
            .arm
            .as_ref()
            .map(|a| arm_state(a, position, heading, local_t));
        State {
            id: self.spec.id,
            class: self.spec.class.clone(),
            kind: self.class.kind.clone(),
            position,
            heading,
            speed,
            slew,
            joints,
            arm,
        }
    }
}

/// A body-frame pose (x forward, y left) placed at `position`, facing `heading`.
fn place_pose(p: &Pose, position: [f64; 2], heading: f64) -> Pose {
    let (s, c) = heading.sin_cos();
    let mut out = *p;
    for j in out.iter_mut() {
        let (x, y) = (j[0], j[1]);
        *j = [
            position[0] + c * x - s * y,
            position[1] + s * x + c * y,
            j[2],
        ];
    }
    out
}

/// Height of an arm's tool above the ground, metres.
pub fn tool_height(a: &crate::scenario::ArmSpec) -> f64 {
    a.base_height_m + a.links_m[0] * 0.6 - 0.2
}

fn arm_state(a: &crate::scenario::ArmSpec, base: [f64; 2], heading: f64, t: f64) -> ArmState {
    let w = a.sweep_deg_s.to_radians();
    let half = a.sweep_half_deg.to_radians().max(1e-6);
    // A triangle-free sweep: sinusoidal, with angular speed w at the centre of the swing.
    let omega = w / half;
    let yaw = heading + half * (omega * t).sin();
    let yaw_rate = half * omega * (omega * t).cos();
    let shoulder = [base[0], base[1], a.base_height_m];
    let (s, c) = yaw.sin_cos();
    let reach1 = a.links_m[0] * 0.8;
    let elbow = [
        base[0] + c * reach1,
        base[1] + s * reach1,
        a.base_height_m + a.links_m[0] * 0.6,
    ];
    let reach2 = reach1 + a.links_m[1];
    let tool = [base[0] + c * reach2, base[1] + s * reach2, tool_height(a)];
    ArmState {
        points: [shoulder, elbow, tool],
        tool_speed: (yaw_rate * reach2).abs(),
        moving_mass_kg: a.moving_mass_kg,
        payload_kg: a.payload_kg,
    }
}

/// All entities of a scenario.
pub struct World {
    pub entities: Vec<Entity>,
}

impl World {
    pub fn new(s: &LoadedScenario) -> Self {
        let classes = s.classes();
        let entities = s
            .scenario
            .entities
            .iter()
            .filter_map(|e| {
                let e = e.get_ref().clone();
                let class = classes.iter().find(|c| c.name == e.class)?.clone();
                Some(Entity::new(e, class))
            })
            .collect();
        World { entities }
    }

    /// Entities present at `t`, in id order.
    pub fn at(&self, t: f64) -> Vec<State> {
        let mut v: Vec<State> = self
            .entities
            .iter()
            .filter(|e| e.present(t))
            .map(|e| e.state(t))
            .collect();
        v.sort_by_key(|s| s.id);
        v
    }
}
