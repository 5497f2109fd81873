//! Source globs with placeholders: `scans/{site}/t{timestep}/*.e57` matches like
//! `scans/*/t*/*.e57`, and each match names its site and timestep.

use std::collections::BTreeMap;
use std::path::Path;

/// What is wrong with a glob's placeholders.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct PatternError(pub String);

/// A glob whose components may hold `{name}` placeholders (each matching one or more
/// characters other than `/`).
#[derive(Debug, Clone, PartialEq)]
pub struct Pattern {
    /// The glob with every placeholder as `*` (without the trailing `/` of folders).
    pub glob: String,
    components: Vec<Vec<Token>>,
    pub names: Vec<String>,
    /// The pattern names folders (it ends with `/`).
    pub folders: bool,
}

#[derive(Debug, Clone, PartialEq)]
enum Token {
    Literal(char),
    /// `*`, `?`, or a class `[...]`: matched by the glob already, taken here as "any run".
    Any,
    Placeholder(String),
}

impl Pattern {
    /// Parses `text` (an absolute glob); errors say what is wrong with a placeholder.
    pub fn parse(text: &str) -> Result<Pattern, PatternError> {
        Self::parse_text(text).map_err(PatternError)
    }

    fn parse_text(text: &str) -> Result<Pattern, String> {
        let folders = text.ends_with('/');
        let trimmed = text.trim_end_matches('/');
        let mut glob = String::new();
        let mut names = Vec::new();
        let mut components = Vec::new();
        for comp in trimmed.split('/') {
            let mut tokens = Vec::new();
            let mut chars = comp.chars().peekable();
            while let Some(c) = chars.next() {
                match c {
                    '{' => {
                        let name: String = chars.by_ref().take_while(|&c| c != '}').collect();
                        if name.is_empty()
                            || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                        {
                            return Err(format!("bad placeholder '{{{name}}}' in '{text}' (a name in braces, like {{site}})"));
                        }
                        if names.contains(&name) {
                            return Err(format!(
                                "placeholder {{{name}}} appears twice in '{text}'"
                            ));
                        }
                        if matches!(tokens.last(), Some(Token::Placeholder(_) | Token::Any)) {
                            return Err(format!("placeholder {{{name}}} must not follow another wildcard directly in '{text}'"));
                        }
                        names.push(name.clone());
                        tokens.push(Token::Placeholder(name));
                        glob.push('*');
                    }
                    '}' => return Err(format!("unmatched '}}' in '{text}'")),
                    '*' | '?' => {
                        if !matches!(tokens.last(), Some(Token::Any)) {
                            tokens.push(Token::Any);
                        }
                        glob.push(c);
                    }
                    '[' => {
                        glob.push(c);
                        for d in chars.by_ref() {
                            glob.push(d);
                            if d == ']' {
                                break;
                            }
                        }
                        tokens.push(Token::Any);
                    }
                    c => {
                        tokens.push(Token::Literal(c));
                        glob.push(c);
                    }
                }
            }
            if comp == "**" && !names.is_empty() {
                return Err(format!("'**' cannot be used with placeholders in '{text}'"));
            }
            glob.push('/');
            components.push(tokens);
        }
        glob.pop();
        if names.is_empty() || !text.contains("**") {
            Ok(Pattern {
                glob,
                components,
                names,
                folders,
            })
        } else {
            Err(format!("'**' cannot be used with placeholders in '{text}'"))
        }
    }

    /// The placeholders' values in `path` (a match of [`Pattern::glob`]).
    pub fn captures(&self, path: &Path) -> Option<BTreeMap<String, String>> {
        let text = path.to_string_lossy();
        let parts: Vec<&str> = text.trim_end_matches('/').split('/').collect();
        if self.names.is_empty() {
            return Some(BTreeMap::new());
        }
        if parts.len() != self.components.len() {
            return None;
        }
        let mut out = BTreeMap::new();
        for (tokens, part) in self.components.iter().zip(parts) {
            let chars: Vec<char> = part.chars().collect();
            if !match_component(tokens, &chars, &mut out) {
                return None;
            }
        }
        Some(out)
    }
}

/// Matches one path component, placeholders taking the shortest run that lets the rest
/// match (so `t{timestep}_x` on `t12_x` gives 12).
fn match_component(tokens: &[Token], text: &[char], out: &mut BTreeMap<String, String>) -> bool {
    match tokens.first() {
        None => text.is_empty(),
        Some(Token::Literal(c)) => {
            text.first() == Some(c) && match_component(&tokens[1..], &text[1..], out)
        }
        Some(t @ (Token::Any | Token::Placeholder(_))) => {
            for n in 1..=text.len() {
                if match_component(&tokens[1..], &text[n..], out) {
                    if let Token::Placeholder(name) = t {
                        out.insert(name.clone(), text[..n].iter().collect());
                    }
                    return true;
                }
            }
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholders_become_wildcards_and_are_read_back_from_matches() {
        let p = Pattern::parse("/d/scans/{site}/t{timestep}/*.e57").unwrap();
        assert_eq!(p.glob, "/d/scans/*/t*/*.e57");
        assert_eq!(p.names, vec!["site", "timestep"]);
        let c = p.captures(Path::new("/d/scans/bonsai/t07/a.e57")).unwrap();
        assert_eq!(c["site"], "bonsai");
        assert_eq!(c["timestep"], "07");
        assert!(p.captures(Path::new("/d/scans/bonsai/a.e57")).is_none());
        let f = Pattern::parse("/d/loadtests/{sequence}/").unwrap();
        assert!(f.folders);
        assert_eq!(f.glob, "/d/loadtests/*");
        assert_eq!(
            f.captures(Path::new("/d/loadtests/braid-a/")).unwrap()["sequence"],
            "braid-a"
        );
        let s = Pattern::parse("/d/{plant}_t{timestep}.png").unwrap();
        let c = s.captures(Path::new("/d/ivy_t3.png")).unwrap();
        assert_eq!((c["plant"].as_str(), c["timestep"].as_str()), ("ivy", "3"));
    }

    #[test]
    fn bad_placeholders_are_errors() {
        for bad in [
            "/d/{}/x",
            "/d/{a b}/x",
            "/d/{a}{b}/x",
            "/d/{a}/{a}",
            "/d/**/{a}/x",
            "/d/a}/x",
        ] {
            assert!(Pattern::parse(bad).is_err(), "{bad}");
        }
    }
}
