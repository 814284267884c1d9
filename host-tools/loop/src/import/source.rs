//! What a demonstration file says about where it was recorded, and whether the plant can
//! replay it: the task must be Lift and the robot one Panda, the plant's environment.
//!
//! - robosuite's `demo.hdf5` (`collect_human_demonstrations.py`'s
//!   `gather_demonstrations_as_hdf5`): `data` attributes `env` (the environment's class
//!   name) and `env_info` (JSON of the `robosuite.make` arguments: `env_name`, `robots`,
//!   `controller_configs`).
//! - robomimic: `data` attribute `env_args`, JSON `{env_name, type, env_kwargs: {robots,
//!   controller_configs, control_freq, …}}`; `type` 1 is robosuite.
//!
//! The controller tells what an action is: robosuite 1.5's composite config
//! (`{"type": "BASIC", "body_parts": {"right": {"type": "JOINT_POSITION", "input_type":
//! "absolute"}}}`) or the older flat one (`{"type": "OSC_POSE", …}`). Only absolute
//! joint-position actions are joint targets as `a3 collect` records them.
use anyhow::{bail, Context};
use serde_json::Value;

/// The task the plant runs.
pub const TASK: &str = "Lift";
/// The robot the plant runs.
pub const ROBOT: &str = "Panda";
/// robomimic's `env_args.type` of a robosuite environment (`EnvType.ROBOSUITE_TYPE`).
pub const ROBOMIMIC_ROBOSUITE_TYPE: i64 = 1;

/// Which layout a file has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// robosuite's `demo.hdf5`.
    Robosuite,
    /// robomimic's dataset layout.
    Robomimic,
}

impl Layout {
    /// Its name on the command line and in the metadata.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Robosuite => "robosuite",
            Layout::Robomimic => "robomimic",
        }
    }
}

/// Where the arm's joint targets of a tick come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Targets {
    /// The action's first 7 numbers (absolute JOINT_POSITION actions: the command itself,
    /// as `a3 collect` records it).
    Actions,
    /// The joints measured at the next tick (any other controller: an end-effector delta
    /// is no joint target; the next joint state is where a position controller must go).
    NextJoints,
}

/// The recording environment, checked to be the plant's.
#[derive(Clone, Debug, PartialEq)]
pub struct SourceEnv {
    /// The task's name (`Lift`).
    pub task: String,
    /// The robots (`["Panda"]`).
    pub robots: Vec<String>,
    /// The arm controller's type (`JOINT_POSITION`, `OSC_POSE`, …), when the file says.
    pub controller: Option<String>,
    /// Where the joint targets come from.
    pub targets: Targets,
}

fn robots_of(v: Option<&Value>) -> Vec<String> {
    match v {
        Some(Value::String(s)) => vec![s.clone()],
        Some(Value::Array(a)) => a
            .iter()
            .map(|r| r.as_str().map_or_else(|| r.to_string(), str::to_string))
            .collect(),
        _ => Vec::new(),
    }
}

/// The arm controller's type and input type from a controller config of either form.
fn arm_controller(c: Option<&Value>) -> (Option<String>, Option<String>) {
    let Some(c) = c else {
        return (None, None);
    };
    let arm = c
        .get("body_parts")
        .and_then(|b| {
            b.get("right")
                .or_else(|| b.get("arms").and_then(|a| a.get("right")))
        })
        .unwrap_or(c);
    let s = |k: &str| arm.get(k).and_then(Value::as_str).map(str::to_string);
    (s("type"), s("input_type"))
}

impl SourceEnv {
    /// From the attributes of `data` (`env`, `env_info`, `env_args`, as JSON values the
    /// plant returned; `None` when absent), checked. `episodes` names what is refused.
    pub fn check(
        layout: Layout,
        attr: impl Fn(&str) -> Option<Value>,
        episodes: &str,
    ) -> anyhow::Result<SourceEnv> {
        let parse = |name: &str| -> anyhow::Result<Value> {
            let v = attr(name).with_context(|| {
                format!(
                    "the group `data` has no attribute `{name}`, which a {} file keeps its \
                     environment in",
                    layout.name()
                )
            })?;
            match v {
                Value::String(s) => serde_json::from_str(&s)
                    .with_context(|| format!("attribute data.{name} is not JSON")),
                other => Ok(other),
            }
        };
        let (task, kwargs) = match layout {
            Layout::Robosuite => {
                let env = attr("env")
                    .with_context(|| {
                        "the group `data` has no attribute `env` (the environment robosuite's \
                         gather_demonstrations_as_hdf5 records)"
                            .to_string()
                    })?
                    .as_str()
                    .map(str::to_string)
                    .context("attribute data.env is not a string")?;
                (env, parse("env_info")?)
            }
            Layout::Robomimic => {
                let args = parse("env_args")?;
                if let Some(t) = args.get("type").and_then(Value::as_i64) {
                    if t != ROBOMIMIC_ROBOSUITE_TYPE {
                        bail!(
                            "{episodes}: recorded in a robomimic environment of type {t}, not \
                             robosuite (type {ROBOMIMIC_ROBOSUITE_TYPE}); the plant replays \
                             only robosuite's {TASK}"
                        );
                    }
                }
                let task = args
                    .get("env_name")
                    .and_then(Value::as_str)
                    .context("data.env_args has no env_name")?
                    .to_string();
                let kw = args.get("env_kwargs").cloned().unwrap_or(Value::Null);
                (task, kw)
            }
        };
        if task != TASK {
            bail!(
                "{episodes}: recorded in robosuite's `{task}` task; the plant replays only \
                 `{TASK}` (its cube, table and camera)"
            );
        }
        let robots = robots_of(kwargs.get("robots"));
        if robots != [ROBOT] {
            bail!(
                "{episodes}: recorded with robot(s) {robots:?}; the plant replays only one \
                 `{ROBOT}` (its joints are the dataset's)"
            );
        }
        let (controller, input) = arm_controller(kwargs.get("controller_configs"));
        let targets = match (controller.as_deref(), input.as_deref()) {
            (Some("JOINT_POSITION"), Some("absolute")) => Targets::Actions,
            _ => Targets::NextJoints,
        };
        Ok(SourceEnv {
            task,
            robots,
            controller,
            targets,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn attrs(pairs: Vec<(&'static str, Value)>) -> impl Fn(&str) -> Option<Value> {
        move |k| pairs.iter().find(|(n, _)| *n == k).map(|(_, v)| v.clone())
    }

    #[test]
    fn a_robosuite_lift_panda_file_with_absolute_joint_actions_takes_its_actions() {
        let ctrl = json!({"type": "BASIC", "body_parts": {"right": {"type": "JOINT_POSITION", "input_type": "absolute"}}});
        let info = json!({"env_name": "Lift", "robots": ["Panda"], "controller_configs": ctrl});
        let a = attrs(vec![
            ("env", json!("Lift")),
            ("env_info", json!(info.to_string())),
        ]);
        let e = SourceEnv::check(Layout::Robosuite, a, "demo_1").unwrap();
        assert_eq!(e.targets, Targets::Actions);
        assert_eq!(e.controller.as_deref(), Some("JOINT_POSITION"));
        // The collection script's default `--robots Panda` is a bare string.
        let info = json!({"env_name": "Lift", "robots": "Panda", "controller_configs": {"type": "OSC_POSE"}});
        let a = attrs(vec![
            ("env", json!("Lift")),
            ("env_info", json!(info.to_string())),
        ]);
        let e = SourceEnv::check(Layout::Robosuite, a, "demo_1").unwrap();
        assert_eq!(e.targets, Targets::NextJoints);
    }

    #[test]
    fn another_task_robot_or_environment_type_is_refused_with_the_reason() {
        let info = json!({"robots": ["Panda"]}).to_string();
        let err = SourceEnv::check(
            Layout::Robosuite,
            attrs(vec![("env", json!("Stack")), ("env_info", json!(info))]),
            "demo_1..demo_2",
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("demo_1..demo_2") && err.contains("`Stack`"),
            "{err}"
        );
        let info = json!({"robots": ["Sawyer"]}).to_string();
        let err = SourceEnv::check(
            Layout::Robosuite,
            attrs(vec![("env", json!("Lift")), ("env_info", json!(info))]),
            "demo_1",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("Sawyer") && err.contains("Panda"), "{err}");
        let args = json!({"env_name": "Lift", "type": 2, "env_kwargs": {"robots": ["Panda"]}});
        let err = SourceEnv::check(
            Layout::Robomimic,
            attrs(vec![("env_args", json!(args.to_string()))]),
            "demo_0",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("type 2"), "{err}");
        let err = SourceEnv::check(Layout::Robomimic, attrs(vec![]), "demo_0")
            .unwrap_err()
            .to_string();
        assert!(err.contains("no attribute `env_args`"), "{err}");
        let ok = json!({"env_name": "Lift", "type": 1, "env_kwargs": {"robots": ["Panda"]}});
        let e = SourceEnv::check(
            Layout::Robomimic,
            attrs(vec![("env_args", json!(ok.to_string()))]),
            "demo_0",
        )
        .unwrap();
        assert_eq!(e.targets, Targets::NextJoints);
    }
}
