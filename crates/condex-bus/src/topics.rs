//! Topic names (`config/topics.toml`).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const DEFAULT_TOPICS: &str = include_str!("../../../config/topics.toml");

#[derive(Debug, thiserror::Error)]
pub enum TopicError {
    #[error("cannot read the topics file {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: field `{field}`: {problem}")]
    Invalid { path: PathBuf, field: &'static str, problem: String },
}

/// The service name of every topic of the cell.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Topics {
    pub raw_depth: String,
    pub depth: String,
    pub grasp_command: String,
    pub grasp_candidates: String,
    pub grasp_outcome: String,
    pub setpoints: String,
    pub arm_state: String,
    pub gripper_command: String,
    pub gripper_state: String,
    pub hw_joint_command: String,
    pub hw_joint_state: String,
    pub hw_gripper_command: String,
    pub hw_gripper_state: String,
    pub heartbeat: String,
    pub estop: String,
    /// Absent in topics files from before it: `grasp/new_object`.
    #[serde(default = "default_new_object")]
    pub new_object: String,
    /// Absent in topics files from before it: `cell/faults`.
    #[serde(default = "default_faults")]
    pub faults: String,
}

fn default_new_object() -> String {
    "grasp/new_object".into()
}

fn default_faults() -> String {
    "cell/faults".into()
}

impl Default for Topics {
    fn default() -> Self {
        Self::from_toml_str(DEFAULT_TOPICS, Path::new("config/topics.toml (embedded)")).expect("the embedded topics file is valid")
    }
}

impl Topics {
    /// The embedded default, or the file at `path`.
    pub fn load(path: Option<&Path>) -> Result<Self, TopicError> {
        match path {
            None => Ok(Self::default()),
            Some(p) => {
                let text = condex_files::read_to_string(p, condex_files::CONFIG_MAX_BYTES)
                    .map_err(|source| TopicError::Read { path: p.to_owned(), source })?;
                Self::from_toml_str(&text, p)
            }
        }
    }

    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, TopicError> {
        let t: Topics = toml::from_str(text).map_err(|e| TopicError::Parse { path: path.to_owned(), message: e.to_string() })?;
        t.validate(path)?;
        Ok(t)
    }

    pub fn all(&self) -> [(&'static str, &str); 17] {
        [
            ("raw_depth", &self.raw_depth),
            ("depth", &self.depth),
            ("grasp_command", &self.grasp_command),
            ("grasp_candidates", &self.grasp_candidates),
            ("grasp_outcome", &self.grasp_outcome),
            ("setpoints", &self.setpoints),
            ("arm_state", &self.arm_state),
            ("gripper_command", &self.gripper_command),
            ("gripper_state", &self.gripper_state),
            ("hw_joint_command", &self.hw_joint_command),
            ("hw_joint_state", &self.hw_joint_state),
            ("hw_gripper_command", &self.hw_gripper_command),
            ("hw_gripper_state", &self.hw_gripper_state),
            ("heartbeat", &self.heartbeat),
            ("estop", &self.estop),
            ("new_object", &self.new_object),
            ("faults", &self.faults),
        ]
    }

    pub fn validate(&self, path: &Path) -> Result<(), TopicError> {
        let invalid = |field, problem: String| TopicError::Invalid { path: path.to_owned(), field, problem };
        let all = self.all();
        for (i, (field, name)) in all.iter().enumerate() {
            if name.is_empty() || name.len() > 200 {
                return Err(invalid(field, format!("{name:?} must be 1 to 200 characters")));
            }
            if let Some(c) = name.chars().find(|c| !(c.is_ascii_lowercase() || c.is_ascii_digit() || "_-/".contains(*c))) {
                return Err(invalid(field, format!("{name:?} has {c:?}; use lowercase letters, digits, '_', '-' and '/'")));
            }
            if name.starts_with('/') || name.ends_with('/') || name.contains("//") || name.ends_with("/event") {
                return Err(invalid(field, format!("{name:?}: no leading, trailing or double '/', and no '/event' suffix (reserved)")));
            }
            if let Some((other, _)) = all[..i].iter().find(|(_, n)| n == name) {
                return Err(invalid(field, format!("{name:?} is also the name of `{other}`")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_topics_load() {
        assert_eq!(Topics::default().arm_state, "arm/state");
    }

    #[test]
    fn bad_files_name_the_field() {
        let p = Path::new("topics.toml");
        let text = DEFAULT_TOPICS.replace("\"arm/state\"", "\"Arm State\"");
        let e = Topics::from_toml_str(&text, p).unwrap_err().to_string();
        assert!(e.contains("`arm_state`") && e.contains("topics.toml"), "{e}");
        let text = DEFAULT_TOPICS.replace("\"arm/state\"", "\"arm/setpoints\"");
        assert!(Topics::from_toml_str(&text, p).unwrap_err().to_string().contains("also the name of `setpoints`"));
        let text = format!("{DEFAULT_TOPICS}\nbogus = \"x\"\n");
        assert!(Topics::from_toml_str(&text, p).unwrap_err().to_string().contains("bogus"));
    }
}
