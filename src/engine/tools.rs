//! External tool versions: each tool a task declares is probed once per run
//! (its probe argv, first non-empty output line) and the string goes into the
//! task key, so upgrading COLMAP reruns the COLMAP tasks.

use std::collections::BTreeMap;
use std::sync::OnceLock;

pub struct ToolVersions {
    /// Tool name -> its probe argv and its version once probed. One cell
    /// per tool: tasks decided at once (the scheduler decides roots in
    /// parallel) wait for one probe instead of each running it.
    tools: BTreeMap<String, (Vec<String>, OnceLock<String>)>,
}

impl ToolVersions {
    /// `probes`: tool name -> argv that prints its version.
    pub fn new(probes: BTreeMap<String, Vec<String>>) -> Self {
        ToolVersions {
            tools: (probes.into_iter())
                .map(|(tool, argv)| (tool, (argv, OnceLock::new())))
                .collect(),
        }
    }

    /// The version string of `tool`, probing it on first use. A tool that
    /// cannot be run gets an `unavailable: ...` version (its tasks then fail
    /// when run, and rerun once it is installed).
    pub fn version(&self, tool: &str) -> anyhow::Result<String> {
        let (argv, version) = self
            .tools
            .get(tool)
            .ok_or_else(|| anyhow::anyhow!("no version probe is registered for tool `{tool}`"))?;
        Ok(version
            .get_or_init(|| {
                let v = probe(argv);
                tracing::debug!("tool {tool}: {v}");
                v
            })
            .clone())
    }
}

fn probe(argv: &[String]) -> String {
    let Some((prog, args)) = argv.split_first() else {
        return "unavailable: empty probe".to_string();
    };
    match std::process::Command::new(prog)
        .args(args)
        .stdin(std::process::Stdio::null())
        .output()
    {
        Ok(out) => {
            // Some tools print their banner to stderr, and `colmap -h` exits
            // non-zero on some builds: the text is what identifies the version.
            let text = [out.stdout, out.stderr].concat();
            let text = String::from_utf8_lossy(&text);
            match text.lines().map(str::trim).find(|l| !l.is_empty()) {
                Some(line) => line.to_string(),
                None => format!("unknown (no output, {})", out.status),
            }
        }
        Err(e) => format!("unavailable: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_take_the_first_line_once() {
        let t = ToolVersions::new(BTreeMap::from([
            (
                "echo".to_string(),
                vec![
                    "sh".into(),
                    "-c".into(),
                    "echo; echo v1.2; echo more".into(),
                ],
            ),
            ("nope".to_string(), vec!["/nonexistent/tool".into()]),
        ]));
        assert_eq!(t.version("echo").unwrap(), "v1.2");
        assert!(t.version("nope").unwrap().starts_with("unavailable"));
        assert!(t.version("unregistered").is_err());
    }

    #[test]
    fn a_tool_asked_for_at_once_is_probed_once() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("probes");
        let t = ToolVersions::new(BTreeMap::from([(
            "slow".to_string(),
            vec![
                "sh".into(),
                "-c".into(),
                format!("echo x >> {}; sleep 0.2; echo v1", log.display()),
            ],
        )]));
        std::thread::scope(|s| {
            for _ in 0..4 {
                s.spawn(|| assert_eq!(t.version("slow").unwrap(), "v1"));
            }
        });
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "x\n");
    }
}
