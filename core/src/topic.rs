//! Topic names and robot names: the one place that spells
//! `handful/<robot>/<topic>`, used for iceoryx2 service names and Zenoh key
//! expressions alike.

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Every topic handful publishes. Each is carried by exactly one message
/// type (see [`crate::msg::MessageInfo::for_topic`]).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum Topic {
    HandState,
    ArmState,
    TrialEvent,
    EstimateCount,
    SimScene,
    PickRound,
}

impl Topic {
    pub const ALL: [Topic; 6] = [
        Topic::HandState,
        Topic::ArmState,
        Topic::TrialEvent,
        Topic::EstimateCount,
        Topic::SimScene,
        Topic::PickRound,
    ];

    /// The topic's path below the robot, e.g. `hand/state`.
    pub const fn path(self) -> &'static str {
        match self {
            Topic::HandState => "hand/state",
            Topic::ArmState => "arm/state",
            Topic::TrialEvent => "trial/event",
            Topic::EstimateCount => "estimate/count",
            Topic::SimScene => "sim/scene",
            Topic::PickRound => "pick/round",
        }
    }

    /// Order among messages with the same stamp: the hand and arm
    /// readings at `t` first, then the scene, the trial event and the
    /// estimates about them (the order a source produces them in), a pick
    /// round's outcome last.
    pub const fn tie_rank(self) -> u8 {
        match self {
            Topic::HandState => 0,
            Topic::ArmState => 1,
            Topic::SimScene => 2,
            Topic::TrialEvent => 3,
            Topic::EstimateCount => 4,
            Topic::PickRound => 5,
        }
    }

    /// The full name `handful/<robot>/<path>`: iceoryx2 service name and
    /// Zenoh key expression.
    pub fn key(self, robot: &RobotName) -> String {
        format!("{PREFIX}/{robot}/{}", self.path())
    }

    /// Splits a full key back into robot and topic.
    pub fn parse_key(key: &str) -> Option<(RobotName, Topic)> {
        let rest = key.strip_prefix(PREFIX)?.strip_prefix('/')?;
        let (robot, path) = rest.split_once('/')?;
        let topic = Topic::ALL.into_iter().find(|t| t.path() == path)?;
        Some((robot.parse().ok()?, topic))
    }

    /// Like [`Topic::parse_key`], also taking a key with a suffix after the
    /// topic (`.../estimate/count/<model version>`, the channel a
    /// re-estimation writes): robot, topic and the suffix if any.
    pub fn parse_key_with_suffix(key: &str) -> Option<(RobotName, Topic, Option<String>)> {
        if let Some((robot, topic)) = Topic::parse_key(key) {
            return Some((robot, topic, None));
        }
        let rest = key.strip_prefix(PREFIX)?.strip_prefix('/')?;
        let (robot, path) = rest.split_once('/')?;
        let (topic, suffix) = Topic::ALL.into_iter().find_map(|t| {
            let s = path.strip_prefix(t.path())?.strip_prefix('/')?;
            (!s.is_empty()).then(|| (t, s.to_string()))
        })?;
        Some((robot.parse().ok()?, topic, Some(suffix)))
    }
}

impl FromStr for Topic {
    type Err = String;
    /// A topic by its path, e.g. `hand/state`.
    fn from_str(s: &str) -> Result<Self, String> {
        Topic::ALL
            .into_iter()
            .find(|t| t.path() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = Topic::ALL.iter().map(|t| t.path()).collect();
                format!("unknown topic {s:?} (known: {})", known.join(", "))
            })
    }
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.path())
    }
}

/// The first chunk of every key.
pub const PREFIX: &str = "handful";

/// A robot's name: one key-expression chunk, so it can never widen a
/// subscription (`*`, `**`) or split a key (`/`).
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct RobotName(String);

impl RobotName {
    /// The robot every command means unless told otherwise (`--robot`).
    pub const DEFAULT: &'static str = "sim";
}

impl Default for RobotName {
    fn default() -> Self {
        RobotName(Self::DEFAULT.to_string())
    }
}

/// The longest robot name accepted; it must fit the fixed-size fields of
/// the messages that carry it.
pub const ROBOT_NAME_MAX: usize = 32;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RobotNameError {
    #[error("robot name is empty")]
    Empty,
    #[error("robot name {0:?} is longer than {ROBOT_NAME_MAX} bytes")]
    TooLong(String),
    #[error(
        "robot name {name:?} contains {ch:?}: use letters, digits, '-' and '_' only \
         (it becomes one chunk of handful/<robot>/<topic>)"
    )]
    BadChar { name: String, ch: char },
}

impl FromStr for RobotName {
    type Err = RobotNameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.is_empty() {
            return Err(RobotNameError::Empty);
        }
        if s.len() > ROBOT_NAME_MAX {
            return Err(RobotNameError::TooLong(s.to_string()));
        }
        if let Some(ch) = s
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
        {
            return Err(RobotNameError::BadChar {
                name: s.to_string(),
                ch,
            });
        }
        Ok(RobotName(s.to_string()))
    }
}

impl TryFrom<String> for RobotName {
    type Error = RobotNameError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<RobotName> for String {
    fn from(r: RobotName) -> String {
        r.0
    }
}

impl RobotName {
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RobotName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_handful_robot_topic() {
        let r: RobotName = "ur5e-lab1".parse().unwrap();
        assert_eq!(Topic::HandState.key(&r), "handful/ur5e-lab1/hand/state");
        assert_eq!(Topic::SimScene.key(&r), "handful/ur5e-lab1/sim/scene");
        for t in Topic::ALL {
            assert_eq!(Topic::parse_key(&t.key(&r)), Some((r.clone(), t)));
        }
        assert_eq!(Topic::parse_key("handful/r/hand/other"), None);
        assert_eq!(Topic::parse_key("other/r/hand/state"), None);
        // A re-estimation's channel: the topic and its model version.
        let key = format!("{}/ball@5ca3e700", Topic::EstimateCount.key(&r));
        assert_eq!(Topic::parse_key(&key), None);
        assert_eq!(
            Topic::parse_key_with_suffix(&key),
            Some((
                r.clone(),
                Topic::EstimateCount,
                Some("ball@5ca3e700".into())
            ))
        );
        assert_eq!(
            Topic::parse_key_with_suffix(&Topic::HandState.key(&r)),
            Some((r.clone(), Topic::HandState, None))
        );
        assert_eq!(Topic::parse_key_with_suffix("handful/r/hand/state/"), None);
        assert_eq!(Topic::parse_key_with_suffix("handful/r/hand/other/x"), None);
    }

    #[test]
    fn topic_paths_are_distinct() {
        for a in Topic::ALL {
            for b in Topic::ALL {
                assert_eq!(a == b, a.path() == b.path());
            }
        }
    }

    #[test]
    fn bad_robot_names_are_named_in_the_error() {
        assert_eq!("".parse::<RobotName>(), Err(RobotNameError::Empty));
        for bad in ["a/b", "robot*", "**", "a b", "r$x", "é"] {
            let err = bad.parse::<RobotName>().unwrap_err();
            assert!(err.to_string().contains(bad), "{err}");
        }
        assert!(matches!(
            "x".repeat(33).parse::<RobotName>(),
            Err(RobotNameError::TooLong(_))
        ));
        assert!(serde_json::from_str::<RobotName>("\"a/b\"").is_err());
    }
}
