//! What the virtual controller serves: the controller outputs of UR's RTDE
//! guide, with their types, for the controller version it reports
//! ([`super::server::CONTROLLER_VERSION`]), and their values for a
//! simulated arm state.
//!
//! Every value the simulation has is computed from it: joint positions,
//! velocities and accelerations, TCP pose, speed and wrench, the joint
//! torques that hold the arm, its payload and the wrist's load (UR's
//! published link masses, quasi-static), the currents and power they take,
//! the elbow, the momentum and the tool accelerometer. What a simulation
//! has no counterpart for (I/O, registers, temperatures, voltages) is a
//! documented constant ([`constants`]). docs/hardware.md lists each.

use std::time::Instant;

use handful_core::arm::{pose_to_iso, ArmModel, ArmPose, Load, Payload, UR5E_LINKS};
use handful_core::msg::{ArmState, ARM_JOINTS};
use handful_core::GRAVITY;
use nalgebra::Vector3;

use super::rtde::{FieldType, Value};

use FieldType::*;

/// The guide's outputs by name, except the register families below.
pub const OUTPUTS: [(&str, FieldType); 76] = [
    ("timestamp", Double),
    ("target_q", Vector6d),
    ("target_qd", Vector6d),
    ("target_qdd", Vector6d),
    ("target_current", Vector6d),
    ("target_moment", Vector6d),
    ("actual_q", Vector6d),
    ("actual_qd", Vector6d),
    ("actual_current", Vector6d),
    ("actual_current_window", Vector6d),
    ("joint_control_output", Vector6d),
    ("actual_TCP_pose", Vector6d),
    ("actual_TCP_speed", Vector6d),
    ("actual_TCP_force", Vector6d),
    ("target_TCP_pose", Vector6d),
    ("target_TCP_speed", Vector6d),
    ("tcp_offset", Vector6d),
    ("actual_digital_input_bits", Uint64),
    ("joint_temperatures", Vector6d),
    ("actual_execution_time", Double),
    ("robot_mode", Int32),
    ("joint_mode", Vector6Int32),
    ("safety_mode", Int32),
    ("safety_status", Int32),
    ("actual_tool_accelerometer", Vector3d),
    ("speed_scaling", Double),
    ("target_speed_fraction", Double),
    ("actual_momentum", Double),
    ("actual_main_voltage", Double),
    ("actual_robot_voltage", Double),
    ("actual_robot_current", Double),
    ("actual_joint_voltage", Vector6d),
    ("actual_digital_output_bits", Uint64),
    ("runtime_state", Uint32),
    ("elbow_position", Vector3d),
    ("elbow_velocity", Vector3d),
    ("robot_status_bits", Uint32),
    ("safety_status_bits", Uint32),
    ("analog_io_types", Uint32),
    ("standard_analog_input0", Double),
    ("standard_analog_input1", Double),
    ("standard_analog_output0", Double),
    ("standard_analog_output1", Double),
    ("io_current", Double),
    ("euromap67_input_bits", Uint32),
    ("euromap67_output_bits", Uint32),
    ("euromap67_24V_voltage", Double),
    ("euromap67_24V_current", Double),
    ("tool_mode", Uint32),
    ("tool_analog_input_types", Uint32),
    ("tool_analog_input0", Double),
    ("tool_analog_input1", Double),
    ("tool_output_voltage", Int32),
    ("tool_output_current", Double),
    ("tool_temperature", Double),
    ("tcp_force_scalar", Double),
    ("output_bit_registers0_to_31", Uint32),
    ("output_bit_registers32_to_63", Uint32),
    ("input_bit_registers0_to_31", Uint32),
    ("input_bit_registers32_to_63", Uint32),
    ("actual_robot_energy_consumed", Double),
    ("actual_robot_braking_energy_dissipated", Double),
    ("encoder0_raw", Int32),
    ("encoder1_raw", Int32),
    ("tool_output_mode", Uint8),
    ("tool_digital_output0_mode", Uint8),
    ("tool_digital_output1_mode", Uint8),
    ("joint_position_deviation_ratio", Double),
    ("collision_detection_ratio", Double),
    ("ft_raw_wrench", Vector6d),
    ("wrench_calc_from_currents", Vector6d),
    ("payload", Double),
    ("payload_cog", Vector3d),
    ("payload_inertia", Vector6d),
    ("script_control_line", Uint32),
    ("time_scale_source", Int32),
];

/// The general-purpose register families: `<prefix><X>` for X in the
/// range, as the guide names them (the lower 64 bit registers are read as
/// the two 32-bit words above).
pub const REGISTERS: [(&str, std::ops::Range<u32>, FieldType); 6] = [
    ("output_bit_register_", 64..128, Bool),
    ("output_int_register_", 0..48, Int32),
    ("output_double_register_", 0..48, Double),
    ("input_bit_register_", 64..128, Bool),
    ("input_int_register_", 0..48, Int32),
    ("input_double_register_", 0..48, Double),
];

/// Outputs of newer controllers than the one the virtual controller
/// reports: answered NOT_FOUND, as a 5.11 controller answers them
/// (`actual_current_as_torque` came with 5.23; the others are in the
/// guide's newest table only).
pub const LATER_OUTPUTS: [&str; 5] = [
    "actual_current_as_torque",
    "actual_TCP_acceleration",
    "target_TCP_acceleration",
    "actual_configurable_digital_input_bits",
    "target_execution_time",
];

/// The type of output `name`, or None when this controller has no such
/// output (it answers NOT_FOUND).
pub fn output_type(name: &str) -> Option<FieldType> {
    if let Some((_, t)) = OUTPUTS.iter().find(|(n, _)| *n == name) {
        return Some(*t);
    }
    REGISTERS.iter().find_map(|(prefix, range, t)| {
        let x = name.strip_prefix(prefix)?;
        // "07" or "+7" is not a register name.
        let ok = !x.is_empty()
            && x.bytes().all(|b| b.is_ascii_digit())
            && (x == "0" || !x.starts_with('0'));
        (ok && x.parse().is_ok_and(|x: u32| range.contains(&x))).then_some(*t)
    })
}

/// Every output name this controller serves, in the guide's order and
/// then the registers'.
pub fn output_names() -> Vec<String> {
    OUTPUTS
        .iter()
        .map(|(n, _)| n.to_string())
        .chain(
            REGISTERS
                .iter()
                .flat_map(|(p, r, _)| r.clone().map(move |x| format!("{p}{x}"))),
        )
        .collect()
}

/// The values the simulation has no counterpart for.
pub mod constants {
    /// robot_mode RUNNING, safety_mode and safety_status NORMAL,
    /// runtime_state PLAYING, joint_mode and tool_mode RUNNING.
    pub const ROBOT_MODE_RUNNING: i32 = 7;
    pub const SAFETY_NORMAL: i32 = 1;
    pub const SAFETY_PROTECTIVE_STOP: i32 = 3;
    pub const RUNTIME_PLAYING: u32 = 2;
    pub const JOINT_MODE_RUNNING: i32 = 253;
    /// Power on (bit 0) and program running (bit 1).
    pub const ROBOT_STATUS_BITS: u32 = 0b11;
    /// Normal mode (bit 0).
    pub const SAFETY_STATUS_BITS: u32 = 0b1;
    /// time_scale_source 1: the speed is not scaled.
    pub const SPEED_NOT_SCALED: i32 = 1;
    /// The 48 V supply of the e-Series joints, V.
    pub const SUPPLY_VOLTS: f64 = 48.0;
    /// Joint and tool temperatures, deg C: an arm warmed up in a lab
    /// (assumed; the simulation has no thermal model).
    pub const TEMPERATURE_C: f64 = 30.0;
    /// Joint torque per ampere of motor current (motor constant times
    /// gear ratio), N m/A, for the three large joints and the three wrist
    /// joints. Universal Robots does not publish these: assumed values of
    /// the right size, so currents are the torques scaled, not measured.
    pub const TORQUE_PER_AMP: [f64; 6] = [13.0, 13.0, 13.0, 9.0, 9.0, 9.0];
}

/// What the virtual controller knows of the arm it serves.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerModel {
    pub arm: ArmModel,
    /// The payload setting: the hand.
    pub payload: Payload,
}

/// One arm state and everything the controller derives from it.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerState {
    pub arm: ArmState,
    /// Joint accelerations from the last two states, rad/s^2.
    pub qdd: [f64; ARM_JOINTS],
    /// TCP linear and angular velocity, base frame.
    pub tcp_speed: [f64; 6],
    /// The torques that hold the arm, the payload and the wrist's load.
    pub torques: [f64; ARM_JOINTS],
    pub currents: [f64; ARM_JOINTS],
    pub elbow: [f64; 3],
    pub elbow_speed: [f64; 3],
    /// Norm of the links' and payload's linear momentum, kg m/s.
    pub momentum: f64,
    /// What an accelerometer in the tool flange reads: the TCP's
    /// acceleration minus gravity, flange frame, m/s^2.
    pub accelerometer: [f64; 3],
    /// The wrist wrench with the payload's weight put back (the sensor's
    /// raw reading), base frame at the TCP.
    pub raw_wrench: [f64; 6],
    /// Mechanical power the joints give (positive) and take (negative),
    /// W, and their sums over time, J.
    pub power_in: f64,
    pub energy_consumed: f64,
    pub braking_energy: f64,
    /// How long deriving this state took, ms (the controller's
    /// execution time).
    pub execution_ms: f64,
    /// The safety system's mode (RTDE's `safety_mode`): normal unless the
    /// source stopped the arm (a protective stop).
    pub safety_mode: i32,
}

fn v3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

impl ControllerState {
    /// The state after `arm`, following `prev` (the state before it, for
    /// accelerations and energies).
    pub fn next(prev: Option<&ControllerState>, arm: &ArmState, model: &ControllerModel) -> Self {
        let started = Instant::now();
        let pose: ArmPose = model.arm.forward(&arm.q);
        let tcp = pose_to_iso(&arm.tcp_pose);
        let tcp_point = tcp.translation.vector;
        let (v, w) = pose.point_velocity(ARM_JOINTS - 1, &tcp_point, &arm.qd);
        let dt = prev
            .map(|p| arm.stamp_ns.saturating_sub(p.arm.stamp_ns) as f64 * 1e-9)
            .filter(|dt| *dt > 0.0);
        let qdd = match (prev, dt) {
            (Some(p), Some(dt)) => std::array::from_fn(|i| (arm.qd[i] - p.arm.qd[i]) / dt),
            _ => [0.0; ARM_JOINTS],
        };
        let accel = match (prev, dt) {
            (Some(p), Some(dt)) => {
                (v - Vector3::new(p.tcp_speed[0], p.tcp_speed[1], p.tcp_speed[2])) / dt
            }
            _ => Vector3::zeros(),
        };
        let weight = pose.payload_weight(&model.payload);
        let force = Vector3::new(arm.wrench[0], arm.wrench[1], arm.wrench[2]);
        let couple = Vector3::new(arm.wrench[3], arm.wrench[4], arm.wrench[5]);
        let mut loads = pose.link_weights().to_vec();
        loads.push(weight);
        // What the world pushes on the hand reaches the arm through it.
        loads.push(Load {
            link: ARM_JOINTS - 1,
            point: tcp_point,
            force,
            couple,
        });
        let torques = pose.holding_torques(&loads);
        let currents = std::array::from_fn(|i| torques[i] / constants::TORQUE_PER_AMP[i]);
        let elbow = pose.links[1].translation.vector;
        let (elbow_speed, _) = pose.point_velocity(1, &elbow, &arm.qd);
        let masses = UR5E_LINKS
            .iter()
            .map(|l| l.mass)
            .chain([model.payload.mass]);
        let momentum = pose
            .link_weights()
            .iter()
            .chain([&weight])
            .zip(masses)
            .map(|(l, m)| pose.point_velocity(l.link, &l.point, &arm.qd).0 * m)
            .sum::<Vector3<f64>>()
            .norm();
        let specific = pose.flange.rotation.inverse() * (accel + Vector3::new(0.0, 0.0, GRAVITY));
        // The payload's weight acts at its centre of gravity: put back in
        // the force and, about the TCP, in the torque.
        let raw_force = force + weight.force;
        let raw_couple = couple + (weight.point - tcp_point).cross(&weight.force);
        let powers: Vec<f64> = (0..ARM_JOINTS).map(|i| torques[i] * arm.qd[i]).collect();
        let power_in: f64 = powers.iter().sum();
        let (mut consumed, mut braking) =
            prev.map_or((0.0, 0.0), |p| (p.energy_consumed, p.braking_energy));
        if let Some(dt) = dt {
            consumed += powers.iter().filter(|p| **p > 0.0).sum::<f64>() * dt;
            braking -= powers.iter().filter(|p| **p < 0.0).sum::<f64>() * dt;
        }
        ControllerState {
            arm: *arm,
            qdd,
            tcp_speed: [v.x, v.y, v.z, w.x, w.y, w.z],
            torques,
            currents,
            elbow: v3(&elbow),
            elbow_speed: v3(&elbow_speed),
            momentum,
            accelerometer: v3(&specific),
            raw_wrench: [
                raw_force.x,
                raw_force.y,
                raw_force.z,
                raw_couple.x,
                raw_couple.y,
                raw_couple.z,
            ],
            power_in,
            energy_consumed: consumed,
            braking_energy: braking,
            execution_ms: started.elapsed().as_secs_f64() * 1e3,
            safety_mode: prev.map_or(constants::SAFETY_NORMAL, |p| p.safety_mode),
        }
    }

    /// Output `name`'s value; None for a name [`output_type`] does not
    /// know.
    pub fn value(&self, name: &str, model: &ControllerModel, epoch_ns: u64) -> Option<Value> {
        use constants::*;
        let a = &self.arm;
        let abs_power: f64 = (0..ARM_JOINTS)
            .map(|i| (self.torques[i] * a.qd[i]).abs())
            .sum();
        let p = &model.payload;
        Some(match name {
            "timestamp" => Value::Double(a.stamp_ns.saturating_sub(epoch_ns) as f64 * 1e-9),
            // The arm follows its targets exactly.
            "actual_q" | "target_q" => Value::Vector6d(a.q),
            "actual_qd" | "target_qd" => Value::Vector6d(a.qd),
            "target_qdd" => Value::Vector6d(self.qdd),
            "target_current" | "actual_current" | "joint_control_output" => {
                Value::Vector6d(self.currents)
            }
            "target_moment" => Value::Vector6d(self.torques),
            "actual_current_window" => Value::Vector6d([0.0; 6]),
            "actual_TCP_pose" | "target_TCP_pose" => Value::Vector6d(a.tcp_pose),
            "actual_TCP_speed" | "target_TCP_speed" => Value::Vector6d(self.tcp_speed),
            "actual_TCP_force" | "wrench_calc_from_currents" => Value::Vector6d(a.wrench),
            "ft_raw_wrench" => Value::Vector6d(self.raw_wrench),
            "tcp_force_scalar" => {
                Value::Double(a.wrench[..3].iter().map(|f| f * f).sum::<f64>().sqrt())
            }
            "tcp_offset" => Value::Vector6d(model.arm.tcp),
            "joint_temperatures" => Value::Vector6d([TEMPERATURE_C; 6]),
            "tool_temperature" => Value::Double(TEMPERATURE_C),
            "actual_execution_time" => Value::Double(self.execution_ms),
            "robot_mode" => Value::Int32(ROBOT_MODE_RUNNING),
            "joint_mode" => Value::Vector6Int32([JOINT_MODE_RUNNING; 6]),
            "tool_mode" => Value::Uint32(JOINT_MODE_RUNNING as u32),
            "safety_mode" | "safety_status" => Value::Int32(self.safety_mode),
            "runtime_state" => Value::Uint32(RUNTIME_PLAYING),
            "robot_status_bits" => Value::Uint32(ROBOT_STATUS_BITS),
            "safety_status_bits" => Value::Uint32(match self.safety_mode {
                SAFETY_NORMAL => SAFETY_STATUS_BITS,
                // The guide's bits: 1 reduced, 2 protective stopped, 3
                // recovery, 4 safeguard stopped, 5 and 6 the emergency
                // stops; 8 violation, 9 fault.
                m @ 2..=7 => 1 << (m - 1),
                8 => 1 << 8,
                9 => 1 << 9,
                _ => 0,
            }),
            "time_scale_source" => Value::Int32(SPEED_NOT_SCALED),
            "actual_tool_accelerometer" => Value::Vector3d(self.accelerometer),
            "speed_scaling" | "target_speed_fraction" => Value::Double(1.0),
            "actual_momentum" => Value::Double(self.momentum),
            "actual_main_voltage" | "actual_robot_voltage" => Value::Double(SUPPLY_VOLTS),
            "actual_joint_voltage" => Value::Vector6d([SUPPLY_VOLTS; 6]),
            // Lossless: the joints' mechanical power drawn from the supply.
            "actual_robot_current" => Value::Double(abs_power / SUPPLY_VOLTS),
            "actual_robot_energy_consumed" => Value::Double(self.energy_consumed),
            "actual_robot_braking_energy_dissipated" => Value::Double(self.braking_energy),
            "elbow_position" => Value::Vector3d(self.elbow),
            "elbow_velocity" => Value::Vector3d(self.elbow_speed),
            "payload" => Value::Double(p.mass),
            "payload_cog" => Value::Vector3d(p.cog),
            // A point mass.
            "payload_inertia" => Value::Vector6d([0.0; 6]),
            "actual_digital_input_bits" | "actual_digital_output_bits" => Value::Uint64(0),
            _ => match output_type(name)? {
                // Nothing wired: I/O, tool I/O, Euromap67, encoders,
                // registers, the script's line and the safety ratios read
                // zero.
                Bool => Value::Bool(false),
                Uint8 => Value::Uint8(0),
                Uint32 => Value::Uint32(0),
                Uint64 => Value::Uint64(0),
                Int32 => Value::Int32(0),
                Double => Value::Double(0.0),
                Vector3d => Value::Vector3d([0.0; 3]),
                Vector6d => Value::Vector6d([0.0; 6]),
                Vector6Int32 => Value::Vector6Int32([0; 6]),
                Vector6Uint32 => Value::Vector6Uint32([0; 6]),
            },
        })
    }
}

#[cfg(test)]
mod tests;
