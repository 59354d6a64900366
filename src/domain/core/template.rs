//! Shell command templates: `{name}` placeholders filled by the caller and
//! shell-quoting of the values put into them. Generic (no SCARED, no cache):
//! the `command` stage's user templates and an external stereo model's
//! command (`domain::matcher::external`) are both expanded here.

/// Replaces `{name}` by `value(name)`; `{{` and `}}` are literal braces.
pub fn expand(
    template: &str,
    mut value: impl FnMut(&str) -> anyhow::Result<String>,
) -> anyhow::Result<String> {
    let mut out = String::with_capacity(template.len());
    let mut rest = template;
    while let Some(i) = rest.find(['{', '}']) {
        out.push_str(&rest[..i]);
        let tail = &rest[i..];
        if tail.starts_with("{{") || tail.starts_with("}}") {
            out.push_str(&tail[..1]);
            rest = &tail[2..];
        } else if let Some(inner) = tail.strip_prefix('{') {
            let end = inner
                .find('}')
                .ok_or_else(|| anyhow::anyhow!("unclosed `{{` in command"))?;
            out.push_str(&value(&inner[..end])?);
            rest = &inner[end + 1..];
        } else {
            anyhow::bail!("unmatched `}}` in command (write `}}}}` for a literal brace)");
        }
    }
    out.push_str(rest);
    Ok(out)
}

/// Every item shell-quoted, space-separated (a list placeholder's value).
pub fn shell_quote_all<S: AsRef<str>>(items: impl IntoIterator<Item = S>) -> String {
    items
        .into_iter()
        .map(|s| crate::util::shell_quote(s.as_ref()))
        .collect::<Vec<_>>()
        .join(" ")
}

/// `sh -c SCRIPT` run in `cwd` (how every templated command runs).
pub fn sh_command(script: &str, cwd: &std::path::Path) -> std::process::Command {
    let mut cmd = std::process::Command::new("sh");
    cmd.arg("-c").arg(script).current_dir(cwd);
    cmd
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expand_substitutes_and_escapes_braces() {
        let r = expand("a {x} {{y}} b", |n| Ok(format!("<{n}>"))).unwrap();
        assert_eq!(r, "a <x> {y} b");
        assert!(expand("a {x", |_| Ok(String::new())).is_err());
        assert!(expand("a } b", |_| Ok(String::new())).is_err());
    }

    #[test]
    fn shell_quote_protects_spaces_and_quotes() {
        use crate::util::shell_quote;
        assert_eq!(shell_quote("/a/b.png"), "/a/b.png");
        assert_eq!(shell_quote("it's here"), r"'it'\''s here'");
        assert_eq!(shell_quote_all(["a b", "c"]), "'a b' c");
        assert_eq!(shell_quote_all(Vec::<String>::new()), "");
    }
}
