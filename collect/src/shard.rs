//! Which part of a run this process collects: `--shard I/N`, or the
//! index a cluster's job array gives each of its tasks.

use serde::{Deserialize, Serialize};

/// One shard of N, numbered from 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("shard {s:?}: write I/N with 1 <= I <= N, e.g. 2/4");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (u32, u32) =
            (i.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
        if index == 0 || count == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 1, count: 1 }
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The environment variables a job array sets for each task.
pub const SLURM_TASK_ID: &str = "SLURM_ARRAY_TASK_ID";
pub const SLURM_TASK_MIN: &str = "SLURM_ARRAY_TASK_MIN";
pub const SLURM_TASK_COUNT: &str = "SLURM_ARRAY_TASK_COUNT";
pub const SLURM_TASK_STEP: &str = "SLURM_ARRAY_TASK_STEP";
/// Kubernetes' Indexed Job: the pod's index, 0 to completions - 1.
pub const K8S_COMPLETION_INDEX: &str = "JOB_COMPLETION_INDEX";

/// This process's shard: `--shard` (`flag`) if given, else a Slurm job
/// array's task (task `SLURM_ARRAY_TASK_MIN` is shard 1 of
/// `SLURM_ARRAY_TASK_COUNT`), else a Kubernetes Indexed Job's pod
/// (`JOB_COMPLETION_INDEX` 0 is shard 1 of `shards`), else the whole run.
/// `shards` (`--shards N`) is the number of shards a cluster runs; with
/// Slurm it must agree with the array. Variables that disagree with the
/// flags, or with each other, are refused, naming the values. `env` looks
/// a variable up (`std::env::var` in the binary).
pub fn shard_from_env(
    flag: Option<Shard>,
    shards: Option<u32>,
    env: impl Fn(&str) -> Option<String>,
) -> Result<Shard, String> {
    let number = |name: &str| -> Result<Option<u32>, String> {
        match env(name) {
            None => Ok(None),
            Some(v) => v
                .trim()
                .parse()
                .map(Some)
                .map_err(|_| format!("{name}={v:?} is not a whole number")),
        }
    };
    let from_env = if let Some(id) = number(SLURM_TASK_ID)? {
        let count = number(SLURM_TASK_COUNT)?
            .ok_or_else(|| format!("{SLURM_TASK_ID}={id} is set but not {SLURM_TASK_COUNT}"))?;
        let min = number(SLURM_TASK_MIN)?.unwrap_or(0);
        if let Some(step) = number(SLURM_TASK_STEP)? {
            if step != 1 {
                return Err(format!(
                    "{SLURM_TASK_STEP}={step}: a collection's job array numbers its tasks one by one (--array=1-{count}, not a step)"
                ));
            }
        }
        if id < min || id - min >= count {
            return Err(format!(
                "{SLURM_TASK_ID}={id} is outside the array of {count} tasks from {min}"
            ));
        }
        if let Some(n) = shards {
            if n != count {
                return Err(format!(
                    "--shards {n} disagrees with {SLURM_TASK_COUNT}={count}"
                ));
            }
        }
        Some((
            Shard {
                index: id - min + 1,
                count,
            },
            format!("{SLURM_TASK_ID}={id}"),
        ))
    } else if let Some(index) = number(K8S_COMPLETION_INDEX)? {
        let count = shards.ok_or_else(|| {
            format!("{K8S_COMPLETION_INDEX}={index} is set: give --shards N, the Job's completions")
        })?;
        if index >= count {
            return Err(format!(
                "{K8S_COMPLETION_INDEX}={index} but --shards {count}: the index runs from 0 to {}",
                count.saturating_sub(1)
            ));
        }
        Some((
            Shard {
                index: index + 1,
                count,
            },
            format!("{K8S_COMPLETION_INDEX}={index}"),
        ))
    } else {
        None
    };
    match (flag, from_env) {
        (Some(f), Some((e, var))) if f != e => Err(format!(
            "--shard {f} disagrees with {var} (shard {e}); give one or the other"
        )),
        (Some(f), _) => Ok(f),
        (None, Some((e, _))) => Ok(e),
        (None, None) => match shards {
            Some(n) => Err(format!(
                "--shards {n} without a job array: no {SLURM_TASK_ID} or {K8S_COMPLETION_INDEX} is set (give --shard I/{n} instead)"
            )),
            None => Ok(Shard::default()),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            vars.iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    fn shard(s: &str) -> Shard {
        s.parse().unwrap()
    }

    #[test]
    fn a_job_arrays_task_is_its_shard() {
        let slurm = [
            (SLURM_TASK_ID, "3"),
            (SLURM_TASK_MIN, "1"),
            (SLURM_TASK_COUNT, "8"),
            (SLURM_TASK_STEP, "1"),
        ];
        assert_eq!(shard_from_env(None, None, env(&slurm)), Ok(shard("3/8")));
        assert_eq!(shard_from_env(None, Some(8), env(&slurm)), Ok(shard("3/8")));
        // Arrays numbered from 0 too.
        let zero = [
            (SLURM_TASK_ID, "0"),
            (SLURM_TASK_MIN, "0"),
            (SLURM_TASK_COUNT, "4"),
        ];
        assert_eq!(shard_from_env(None, None, env(&zero)), Ok(shard("1/4")));
        let k8s = [(K8S_COMPLETION_INDEX, "5")];
        assert_eq!(shard_from_env(None, Some(6), env(&k8s)), Ok(shard("6/6")));
        // The flag alone, agreeing variables, nothing at all.
        assert_eq!(
            shard_from_env(Some(shard("2/3")), None, env(&[])),
            Ok(shard("2/3"))
        );
        assert_eq!(
            shard_from_env(Some(shard("3/8")), None, env(&slurm)),
            Ok(shard("3/8"))
        );
        assert_eq!(shard_from_env(None, None, env(&[])), Ok(Shard::default()));
    }

    #[test]
    fn variables_that_disagree_are_refused_by_value() {
        let slurm = [
            (SLURM_TASK_ID, "3"),
            (SLURM_TASK_MIN, "1"),
            (SLURM_TASK_COUNT, "8"),
        ];
        let err = |flag, shards, vars: &[(&str, &str)]| {
            shard_from_env(flag, shards, env(vars)).unwrap_err()
        };
        let e = err(Some(shard("2/8")), None, &slurm);
        assert!(
            e.contains("--shard 2/8") && e.contains("SLURM_ARRAY_TASK_ID=3"),
            "{e}"
        );
        let e = err(None, Some(4), &slurm);
        assert!(
            e.contains("--shards 4") && e.contains("SLURM_ARRAY_TASK_COUNT=8"),
            "{e}"
        );
        let e = err(
            None,
            None,
            &[
                (SLURM_TASK_ID, "9"),
                (SLURM_TASK_MIN, "1"),
                (SLURM_TASK_COUNT, "8"),
            ],
        );
        assert!(e.contains("SLURM_ARRAY_TASK_ID=9"), "{e}");
        let e = err(None, None, &[(SLURM_TASK_ID, "2")]);
        assert!(e.contains("SLURM_ARRAY_TASK_COUNT"), "{e}");
        let e = err(None, None, &[(SLURM_TASK_ID, "x"), (SLURM_TASK_COUNT, "8")]);
        assert!(e.contains("SLURM_ARRAY_TASK_ID=\"x\""), "{e}");
        let e = err(
            None,
            None,
            &[
                (SLURM_TASK_ID, "2"),
                (SLURM_TASK_COUNT, "8"),
                (SLURM_TASK_STEP, "2"),
            ],
        );
        assert!(e.contains("SLURM_ARRAY_TASK_STEP=2"), "{e}");
        let e = err(None, None, &[(K8S_COMPLETION_INDEX, "1")]);
        assert!(e.contains("--shards"), "{e}");
        let e = err(None, Some(4), &[(K8S_COMPLETION_INDEX, "4")]);
        assert!(
            e.contains("JOB_COMPLETION_INDEX=4") && e.contains("--shards 4"),
            "{e}"
        );
        let e = err(Some(shard("1/4")), Some(4), &[(K8S_COMPLETION_INDEX, "2")]);
        assert!(e.contains("--shard 1/4"), "{e}");
        let e = err(None, Some(4), &[]);
        assert!(e.contains("--shards 4 without a job array"), "{e}");
    }
}
