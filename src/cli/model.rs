//! Asking the hand and arm models, and the messages' schemas.

use super::*;

#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
pub(super) enum ModelCommand {
    /// Barrett BH8-282 forward kinematics: M/D/P points and the 96 tactile
    /// cells in the hand frame for one 7-joint reading.
    Hand(HandArgs),
    /// UR5e forward kinematics (--q) or inverse kinematics (--pose).
    Arm(ArmArgs),
}

#[derive(Args)]
pub(super) struct HandArgs {
    /// spread,f1_inner,f1_outer,f2_inner,f2_outer,f3_inner,f3_outer.
    #[arg(long, value_parser = joints7, allow_hyphen_values = true)]
    joints: [f64; 7],
    /// Joints are in degrees (default radians).
    #[arg(long)]
    deg: bool,
    /// List all 96 cells in the text output.
    #[arg(long)]
    cells: bool,
    /// A hand model JSON file overriding the BH8-282 defaults.
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
#[command(group(ArgGroup::new("target").required(true).args(["q", "pose"])))]
pub(super) struct ArmArgs {
    /// Joint angles q1..q6 for forward kinematics.
    #[arg(long, value_parser = joints6, allow_hyphen_values = true)]
    q: Option<[f64; 6]>,
    /// TCP pose x,y,z,rx,ry,rz (m, rotation vector in rad) for inverse
    /// kinematics.
    #[arg(long, value_parser = pose6, allow_hyphen_values = true)]
    pose: Option<UrPose>,
    /// Seed q1..q6 for picking the nearest inverse solution.
    #[arg(long, value_parser = joints6, allow_hyphen_values = true, conflicts_with = "q")]
    seed: Option<[f64; 6]>,
    /// Joint angles (--q, --seed) are in degrees (default radians).
    #[arg(long)]
    deg: bool,
    /// The hand frame on the flange, x,y,z,rx,ry,rz.
    #[arg(long, value_parser = pose6, allow_hyphen_values = true)]
    mount: Option<UrPose>,
    /// The controller's TCP on the flange, x,y,z,rx,ry,rz.
    #[arg(long, value_parser = pose6, allow_hyphen_values = true)]
    tcp: Option<UrPose>,
    /// An arm model JSON file overriding the UR5e defaults.
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct SchemaArgs {
    /// Only this topic's message.
    #[arg(long, value_enum)]
    topic: Option<Topic>,
    /// Write one <name>.schema.json per message into DIR instead.
    #[arg(long, value_name = "DIR", conflicts_with = "topic")]
    out: Option<PathBuf>,
}

pub(super) fn cmd_model(command: ModelCommand) -> anyhow::Result<()> {
    match command {
        ModelCommand::Hand(a) => {
            let model = match &a.model {
                Some(p) => load_json::<HandModel>(p, "hand model")?,
                None => HandModel::default(),
            };
            let joints = unit(a.deg).to_rad(a.joints);
            print(&report::hand_report(&model, joints, a.cells)?, a.json)
        }
        ModelCommand::Arm(a) => {
            let mut model = match &a.model {
                Some(p) => load_json::<ArmModel>(p, "arm model")?,
                None => ArmModel::default(),
            };
            model.mount = a.mount.unwrap_or(model.mount);
            model.tcp = a.tcp.unwrap_or(model.tcp);
            let u = unit(a.deg);
            match (a.q, a.pose) {
                (Some(q), _) => print(&report::arm_fk_report(&model, u.to_rad(q))?, a.json),
                (None, Some(pose)) => {
                    let seed = u.to_rad(a.seed.unwrap_or([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]));
                    print(&report::arm_ik_report(&model, pose, seed)?, a.json)
                }
                (None, None) => unreachable!("clap requires --q or --pose"),
            }
        }
    }
}

pub(super) fn cmd_schema(a: SchemaArgs) -> anyhow::Result<()> {
    if let Some(dir) = a.out {
        for path in write_json_schemas(&dir)
            .with_context(|| format!("writing schemas to {}", dir.display()))?
        {
            out(&format!("{}\n", path.display()))?;
        }
        return Ok(());
    }
    let schemas: Vec<_> = match a.topic {
        Some(t) => vec![(MessageInfo::for_topic(t).json_schema)()],
        None => handful_core::msg::messages()
            .iter()
            .map(|m| (m.json_schema)())
            .collect(),
    };
    let text = if schemas.len() == 1 {
        serde_json::to_string_pretty(&schemas[0])?
    } else {
        serde_json::to_string_pretty(&schemas)?
    };
    out(&(text + "\n"))
}
