//! How the command-line programs print an error: one line, as anyhow's `{:#}` does, without
//! saying anything twice.

/// `e` and its causes as one line, `outer: inner: ...`, like `{:#}`, but without a cause that
/// the message before it already ends with. Many error variants name their source in their own
/// message and also return it from `source()` (thiserror does so for a field called `source`),
/// and `{:#}` would print it twice: "x.ply: No such file or directory (os error 2): No such file
/// or directory (os error 2)".
pub fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    let mut previous = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if previous.ends_with(&text) && !previous.is_empty() {
            previous = text;
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
        previous = text;
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, thiserror::Error)]
    #[error("{path}: {source}")]
    struct Named {
        path: String,
        source: std::io::Error,
    }

    #[test]
    fn a_source_already_in_the_message_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let e = anyhow::Error::new(Named { path: "a.ply".into(), source: io }).context("reading the model");
        assert_eq!(format!("{e:#}"), "reading the model: a.ply: No such file: No such file");
        assert_eq!(one_line(&e), "reading the model: a.ply: No such file");
    }

    #[test]
    fn distinct_causes_are_all_kept() {
        let e = anyhow::anyhow!("inner").context("middle").context("outer");
        assert_eq!(one_line(&e), format!("{e:#}"));
        assert_eq!(one_line(&e), "outer: middle: inner");
    }
}
