//! Features the analytical methods read off a frame.

use nalgebra::Vector3;

use handful_core::arm::ArmModel;
use handful_core::hand::HandModel;

use crate::TrialInput;

/// The vertical component of the tactile forces in the world frame, N:
/// each cell's pressure times its area is a force pressing into the cell
/// (along minus its normal); the hand model places the cell normals, the
/// arm's joints orient the hand. Positive when the cells carry load
/// downwards, as a held object's weight does.
pub fn vertical_tactile_force(hand: &HandModel, arm: &ArmModel, input: &TrialInput) -> f64 {
    let pose = hand.forward(&input.hand.joints);
    let hand_in_world = arm.forward(&input.arm.q).hand;
    let t = &input.hand.tactile;
    let pads = [&t.palm, &t.f1, &t.f2, &t.f3];
    let mut total = 0.0;
    for cell in hand.tactile_cells(&pose) {
        let pressure = pads[cell.pad.index()][cell.index];
        let spec = &hand.tactile.pad(cell.pad)[cell.index];
        let normal_world = hand_in_world.rotation * Vector3::from(cell.normal);
        // The object pushes the cell along -normal; "downwards" is -z.
        let push = -normal_world * (pressure * spec.area_cm2());
        total += -push.z;
    }
    total
}
