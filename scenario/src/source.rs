//! Scenario inheritance: `extends = "../paper-circle.toml"` and its resolution into one
//! self-contained TOML text ([`Source`]).
//!
//! Rules (README.md, "Scenarios"):
//! - `extends` names the base file, relative to the folder of the file that writes it; a
//!   base may extend another (a chain); a file met twice in a chain is a cycle, refused with
//!   the chain named;
//! - the file's own keys override the base's; a table is merged key by key, except a table
//!   whose `kind` differs from a `kind` the base writes (`[path] kind = "line"` over the
//!   circle's `kind = "circle"`), which replaces the base's table whole (`[current] kind =
//!   "tidal"` over a base that writes no kind merges: `v_x` and `v_y` stay);
//! - `[[faults]]` entries are appended after the base's; any other array replaces the base's;
//! - an error in the merged scenario names the file, the line and the key where the bad value
//!   was written (the base's file for a value the file inherits).
//!
//! A file that extends nothing is its own text, byte for byte. The resolved text is what the
//! launcher sends to the nodes and the recorder keeps, so a recording stands alone.

use crate::{line_of, Scenario, ScenarioError};
use std::path::{Path, PathBuf};
use toml_edit::{DocumentMut, ImDocument, Item, Table};

/// The key that names a file's base.
pub const EXTENDS: &str = "extends";

/// The array whose entries a file appends to its base's rather than replacing them.
const APPENDED: &str = "faults";

/// Position given to the tables a file adds to its base: after the base's own tables.
const ADDED_TABLES_FROM: usize = 1 << 20;

/// One file of a chain: its name as the user or the `extends` key wrote it, and its text.
#[derive(Debug, Clone, PartialEq)]
struct Layer {
    origin: String,
    text: String,
}

/// A scenario file with its `extends` chain resolved into one TOML text.
#[derive(Debug, Clone, PartialEq)]
pub struct Source {
    /// The file the user named.
    pub origin: String,
    /// The scenario as one TOML text: the file's own text if it extends nothing, else its
    /// bases' text with its own keys merged over them.
    pub toml: String,
    /// The chain: the named file first, then its base, the base's base, …
    layers: Vec<Layer>,
}

impl Source {
    /// Read a scenario file and every file of its `extends` chain.
    pub fn read(path: &Path) -> Result<Source, ScenarioError> {
        let mut layers: Vec<Layer> = Vec::new();
        // Each file is parsed once: its base is read from it, and the merge uses it.
        let mut docs: Vec<DocumentMut> = Vec::new();
        let mut seen: Vec<PathBuf> = Vec::new();
        let mut next = Some((path.to_path_buf(), path.display().to_string()));
        while let Some((file, origin)) = next.take() {
            let text = read_text(&file, &origin, layers.last())?;
            let canonical = std::fs::canonicalize(&file).unwrap_or_else(|_| file.clone());
            if let Some(first) = seen.iter().position(|p| *p == canonical) {
                let mut chain: Vec<&str> =
                    layers[first..].iter().map(|l| l.origin.as_str()).collect();
                chain.push(&origin);
                let Some(closing) = layers.last() else {
                    unreachable!("a cycle needs a file that extends")
                };
                return Err(extends_error(
                    closing,
                    format!(
                        "`extends` makes a cycle: {}; a scenario cannot be its own base",
                        chain.join(" → ")
                    ),
                ));
            }
            seen.push(canonical);
            let layer = Layer { origin, text };
            let doc = parse_doc(&layer)?.into_mut();
            next = base_of(&layer, &doc, &file)?;
            layers.push(layer);
            docs.push(doc);
        }
        let toml = if layers.len() == 1 {
            layers[0].text.clone()
        } else {
            merged(&layers, docs)
        };
        Ok(Source {
            origin: path.display().to_string(),
            toml,
            layers,
        })
    }

    /// The files of the chain, the named one first.
    pub fn chain(&self) -> impl Iterator<Item = &str> {
        self.layers.iter().map(|l| l.origin.as_str())
    }

    /// Parse and check the resolved scenario; an error names the file of the chain, the line
    /// and the key where the bad value was written.
    pub fn parse(&self) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml(&self.toml, &self.origin).map_err(|e| self.locate(e))
    }

    /// An error about the value of dotted `key` found after parsing (an FMU that does not fit
    /// its mapping): the file of the chain, the line and the key where it was written.
    pub fn error_at(&self, key: &str, message: impl Into<String>) -> ScenarioError {
        self.locate(ScenarioError {
            origin: self.origin.clone(),
            line: crate::line_of_key(&self.toml, key),
            key: key.to_string(),
            message: message.into(),
        })
    }

    /// Where in the chain the merged text's line `e.line` was written.
    fn locate(&self, e: ScenarioError) -> ScenarioError {
        if self.layers.len() < 2 || e.line == 0 {
            return e;
        }
        let Some(path) = path_on_line(&self.toml, e.line) else {
            return e;
        };
        match self.written_at(&path) {
            Some((layer, line)) => ScenarioError {
                origin: layer.origin.clone(),
                line,
                ..e
            },
            None => e,
        }
    }

    /// The file and line that wrote the merged key `path` (or its nearest written parent).
    fn written_at(&self, path: &[String]) -> Option<(&Layer, usize)> {
        if path.len() >= 2 && path[0] == APPENDED {
            // Merged entries: the deepest base's first, the named file's last.
            let mut index: usize = path[1].parse().ok()?;
            for layer in self.layers.iter().rev() {
                let count = count_appended(&layer.text);
                if index < count {
                    let mut local = path.to_vec();
                    local[1] = index.to_string();
                    return Some((layer, find_key(&layer.text, &local).1));
                }
                index -= count;
            }
            return None;
        }
        // The nearest file that writes the whole key, else the one that writes most of it.
        let mut best: Option<(&Layer, usize, usize)> = None;
        for layer in &self.layers {
            let (depth, line) = find_key(&layer.text, path);
            if depth == path.len() {
                return Some((layer, line));
            }
            if depth > best.map_or(0, |b| b.1) {
                best = Some((layer, depth, line));
            }
        }
        best.map(|(layer, _, line)| (layer, line))
    }
}

fn read_text(file: &Path, origin: &str, by: Option<&Layer>) -> Result<String, ScenarioError> {
    std::fs::read_to_string(file).map_err(|e| match by {
        None => ScenarioError {
            origin: origin.to_string(),
            line: 0,
            key: String::new(),
            message: format!("cannot read the scenario file: {e}"),
        },
        Some(child) => extends_error(
            child,
            format!(
                "cannot read the base scenario {origin}: {e} (`extends` is relative to this file's folder)"
            ),
        ),
    })
}

/// An error at the `extends` key of `layer`.
fn extends_error(layer: &Layer, message: String) -> ScenarioError {
    ScenarioError {
        origin: layer.origin.clone(),
        line: find_key(&layer.text, &[EXTENDS.to_string()]).1,
        key: EXTENDS.to_string(),
        message,
    }
}

/// The base a file names (path to read, name for messages), if any.
fn base_of(
    layer: &Layer,
    doc: &DocumentMut,
    file: &Path,
) -> Result<Option<(PathBuf, String)>, ScenarioError> {
    let Some(item) = doc.get(EXTENDS) else {
        return Ok(None);
    };
    let Some(rel) = item.as_str() else {
        return Err(extends_error(
            layer,
            "expected the base scenario's file name, relative to this file's folder (a string such as \"../paper-circle.toml\")".into(),
        ));
    };
    // Read as written (a `..` after a symbolic link is the link's parent); named without
    // the `dir/..` pairs.
    let base = file.parent().unwrap_or(Path::new("")).join(rel);
    let name = lexical(&base).display().to_string();
    Ok(Some((base, name)))
}

/// A path with `dir/..` pairs taken out (`scenarios/faults/../paper-circle.toml` →
/// `scenarios/paper-circle.toml`), for messages; a leading `..` stays.
fn lexical(path: &Path) -> PathBuf {
    use std::path::Component;
    let mut out: Vec<Component> = Vec::new();
    for c in path.components() {
        match (c, out.last()) {
            (Component::CurDir, _) => {}
            (Component::ParentDir, Some(Component::Normal(_))) => {
                out.pop();
            }
            _ => out.push(c),
        }
    }
    out.iter().collect()
}

fn parse_doc(layer: &Layer) -> Result<ImDocument<&str>, ScenarioError> {
    ImDocument::parse(layer.text.as_str()).map_err(|e| {
        let line = e.span().map(|s| line_of(&layer.text, s.start)).unwrap_or(0);
        ScenarioError {
            origin: layer.origin.clone(),
            line,
            key: crate::key_on_line(&layer.text, line),
            message: e.message().replace('\n', " "),
        }
    })
}

/// The chain's files (`docs`, one per layer, the named file first) merged, the deepest base
/// first.
fn merged(layers: &[Layer], mut docs: Vec<DocumentMut>) -> String {
    let Some(mut acc) = docs.pop() else {
        unreachable!("a chain has a file")
    };
    let mut position = ADDED_TABLES_FROM;
    while let Some(mut over) = docs.pop() {
        over.remove(EXTENDS);
        merge(acc.as_table_mut(), over.as_table(), &mut position);
    }
    // A comment after a file's last key would follow the appended tables, read as theirs.
    acc.set_trailing("");
    let chain: Vec<&str> = layers.iter().map(|l| l.origin.as_str()).collect();
    format!(
        "# Resolved scenario: {} (each file's keys over its base's, its fault blocks after the base's).\n{acc}",
        chain.join(" extends ")
    )
}

impl From<Source> for protocol::ScenarioText {
    /// The resolved text, as the launcher serves it and the recorder keeps it.
    fn from(s: Source) -> protocol::ScenarioText {
        protocol::ScenarioText {
            origin: s.origin,
            toml: s.toml,
        }
    }
}

/// Merge `over`'s keys into `base` by the module's rules.
fn merge(base: &mut Table, over: &Table, position: &mut usize) {
    for (key, item) in over.iter() {
        match (base.get_mut(key), item) {
            (Some(Item::Table(b)), Item::Table(o)) if !other_kind(b, o) => merge(b, o, position),
            (Some(Item::ArrayOfTables(b)), Item::ArrayOfTables(o)) if key == APPENDED => {
                for t in o.iter() {
                    let mut t = t.clone();
                    place(&mut t, position);
                    b.push(t);
                }
            }
            _ => {
                let mut item = item.clone();
                place_item(&mut item, position);
                base.insert(key, item);
            }
        }
    }
}

/// Whether `over` names a `kind` other than the one `base` writes.
fn other_kind(base: &Table, over: &Table) -> bool {
    let kind = |t: &Table| t.get("kind").and_then(|i| i.as_str().map(str::to_string));
    matches!((kind(base), kind(over)), (Some(b), Some(o)) if b != o)
}

/// Give a table taken from a later file a place after the base's tables.
fn place(t: &mut Table, position: &mut usize) {
    t.set_position(*position);
    *position += 1;
    for (_, item) in t.iter_mut() {
        place_item(item, position);
    }
}

fn place_item(item: &mut Item, position: &mut usize) {
    match item {
        Item::Table(t) => place(t, position),
        Item::ArrayOfTables(a) => a.iter_mut().for_each(|t| place(t, position)),
        _ => {}
    }
}

/// How many `[[faults]]` entries a file writes itself.
fn count_appended(text: &str) -> usize {
    ImDocument::parse(text)
        .ok()
        .and_then(|d| {
            d.get(APPENDED)
                .and_then(|i| i.as_array_of_tables())
                .map(|a| a.len())
        })
        .unwrap_or(0)
}

/// How many leading parts of the dotted key `path` a text writes, and the 1-based line of the
/// deepest one (0 if none).
pub(crate) fn find_key(text: &str, path: &[String]) -> (usize, usize) {
    let Ok(doc) = ImDocument::parse(text) else {
        return (0, 0);
    };
    let mut item: &Item = doc.as_item();
    let (mut depth, mut line) = (0, 0);
    for part in path {
        let next = match part.parse::<usize>() {
            Ok(i) => item.get(i),
            Err(_) => item.get(part.as_str()),
        };
        let Some(next) = next else { break };
        let span = match next {
            Item::Table(t) => t.span(),
            other => other.span(),
        };
        if let Some(span) = span {
            line = line_of(text, span.start);
        }
        depth += 1;
        item = next;
    }
    (depth, line)
}

/// The dotted key written on a 1-based line of a text (`faults.2.start`), the deepest one
/// whose key, header or value starts or runs on that line.
fn path_on_line(text: &str, line: usize) -> Option<Vec<String>> {
    let doc = ImDocument::parse(text).ok()?;
    let start: usize = text
        .split_inclusive('\n')
        .take(line - 1)
        .map(str::len)
        .sum();
    let end = start + text.split_inclusive('\n').nth(line - 1).map_or(0, str::len);
    let on = |span: Option<std::ops::Range<usize>>| {
        span.is_some_and(|s| s.start < end && s.end.max(s.start + 1) > start)
    };
    fn walk(
        table: &Table,
        on: &dyn Fn(Option<std::ops::Range<usize>>) -> bool,
        prefix: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        let mut found = None;
        for (key, item) in table.iter() {
            prefix.push(key.to_string());
            let key_span = table.key(key).and_then(|k| k.span());
            let deeper = match item {
                Item::Table(t) => {
                    let here = on(t.span()).then(|| prefix.clone());
                    walk(t, on, prefix).or(here)
                }
                Item::ArrayOfTables(a) => {
                    let mut hit = None;
                    for (i, t) in a.iter().enumerate() {
                        prefix.push(i.to_string());
                        let here = on(t.span()).then(|| prefix.clone());
                        hit = hit.or(walk(t, on, prefix).or(here));
                        prefix.pop();
                    }
                    hit
                }
                Item::Value(v) => (on(key_span) || on(v.span())).then(|| prefix.clone()),
                Item::None => None,
            };
            prefix.pop();
            found = found.or(deeper);
        }
        found
    }
    walk(doc.as_table(), &on, &mut Vec::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A folder of scenario files, removed on drop.
    struct Files(PathBuf);

    impl Files {
        fn new(tag: &str) -> Files {
            let d =
                std::env::temp_dir().join(format!("scenario-source-{tag}-{}", std::process::id()));
            std::fs::create_dir_all(d.join("sub")).unwrap();
            Files(d)
        }
        fn write(&self, name: &str, text: &str) -> PathBuf {
            let p = self.0.join(name);
            std::fs::write(&p, text).unwrap();
            p
        }
    }

    impl Drop for Files {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn base() -> String {
        crate::tests::CIRCLE.to_string()
    }

    fn line_of_text(text: &str, starts: &str) -> usize {
        text.lines().position(|l| l.starts_with(starts)).unwrap() + 1
    }

    #[test]
    fn a_file_that_extends_nothing_is_its_own_text() {
        let f = Files::new("plain");
        let p = f.write("a.toml", &base());
        let s = Source::read(&p).unwrap();
        assert_eq!(s.toml, base());
        assert_eq!(s.chain().count(), 1);
        assert_eq!(
            s.parse().unwrap(),
            Scenario::from_toml(&base(), "x").unwrap()
        );
    }

    #[test]
    fn own_keys_override_tables_merge_and_faults_append() {
        let f = Files::new("merge");
        let with_fault = format!(
            "{}\n[fault_layer]\nseed = 3\n\n[[faults]]\nkind = \"drop\"\nstart = 1.0\nend = 2.0\nprobability = 0.5\n",
            base()
        );
        f.write("base.toml", &with_fault);
        let p = f.write(
            "sub/child.toml",
            "extends = \"../base.toml\"\nname = \"child\"\n\n[guidance]\ndelta = 60.0\n\n[[faults]]\nkind = \"delay\"\nstart = 3.0\nend = 4.0\nms = 100.0\n",
        );
        let s = Source::read(&p).unwrap();
        let got = s.parse().unwrap();
        let mut want_text = with_fault.replace("delta = 50.0", "delta = 60.0");
        want_text = want_text.replacen("name = \"t\"", "name = \"child\"", 1);
        want_text.push_str("\n[[faults]]\nkind = \"delay\"\nstart = 3.0\nend = 4.0\nms = 100.0\n");
        let want = Scenario::from_toml(&want_text, "want").unwrap();
        assert_eq!(got, want);
        assert_eq!(got.faults, want.faults);
        assert_eq!(got.faults.faults.len(), 2);
        assert_eq!(
            (got.name.as_str(), got.delta, got.u_rd),
            ("child", 60.0, 5.0)
        );
        let chain: Vec<&str> = s.chain().collect();
        assert!(chain[1].ends_with("base.toml"), "{chain:?}");
        // The resolved text is a scenario of its own: no `extends`, reads the same.
        assert!(!s.toml.contains("extends ="), "{}", s.toml);
        assert_eq!(Scenario::from_toml(&s.toml, "resolved").unwrap(), got);
    }

    #[test]
    fn chains_resolve_nearest_first() {
        let f = Files::new("chain");
        f.write("a.toml", &base());
        f.write(
            "b.toml",
            "extends = \"a.toml\"\n[guidance]\ndelta = 60.0\nu_rd = 4.0\n",
        );
        let p = f.write("c.toml", "extends = \"b.toml\"\n[guidance]\ndelta = 70.0\n");
        let s = Source::read(&p).unwrap();
        assert_eq!(s.chain().count(), 3);
        let sc = s.parse().unwrap();
        assert_eq!((sc.delta, sc.u_rd, sc.k_ur), (70.0, 4.0, 0.1));
    }

    #[test]
    fn a_different_kind_replaces_the_table() {
        let f = Files::new("kind");
        f.write("a.toml", &base());
        let p = f.write(
            "line.toml",
            "extends = \"a.toml\"\n[path]\nkind = \"line\"\npsi_f_deg = 0.0\norigin_x = 0.0\norigin_y = 0.0\n",
        );
        let sc = Source::read(&p).unwrap().parse().unwrap();
        assert!(
            matches!(sc.path, crate::PathSpec::Line { .. }),
            "{:?}",
            sc.path
        );
    }

    #[test]
    fn base_names_drop_dir_dot_dot_pairs() {
        assert_eq!(
            lexical(Path::new("scenarios/faults/../paper-circle.toml")),
            Path::new("scenarios/paper-circle.toml")
        );
        assert_eq!(
            lexical(Path::new("../a/./b/../c.toml")),
            Path::new("../a/c.toml")
        );
        assert_eq!(lexical(Path::new("/x/../y.toml")), Path::new("/y.toml"));
    }

    #[test]
    fn a_cycle_is_refused_with_its_chain() {
        let f = Files::new("cycle");
        f.write("a.toml", "extends = \"b.toml\"\nname = \"a\"\n");
        f.write("b.toml", "name = \"b\"\nextends = \"c.toml\"\n");
        f.write("c.toml", "extends = \"a.toml\"\n");
        let e = Source::read(&f.0.join("a.toml")).unwrap_err();
        let msg = e.to_string();
        assert!(e.origin.ends_with("c.toml"), "{msg}");
        assert_eq!((e.line, e.key.as_str()), (1, "extends"), "{msg}");
        assert!(msg.contains("makes a cycle"), "{msg}");
        let chain = msg.split("cycle: ").nth(1).unwrap();
        let names: Vec<&str> = chain
            .split(';')
            .next()
            .unwrap()
            .split(" → ")
            .map(|n| n.rsplit('/').next().unwrap())
            .collect();
        assert_eq!(names, ["a.toml", "b.toml", "c.toml", "a.toml"], "{msg}");
        // A file that names itself.
        let p = f.write("self.toml", "extends = \"self.toml\"\n");
        assert!(Source::read(&p)
            .unwrap_err()
            .message
            .contains("makes a cycle"));
    }

    #[test]
    fn a_missing_or_mistyped_base_names_the_extends_line() {
        let f = Files::new("missing");
        let p = f.write("a.toml", "name = \"a\"\nextends = \"nowhere.toml\"\n");
        let e = Source::read(&p).unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (2, "extends"), "{e}");
        assert!(e.message.contains("cannot read the base scenario"), "{e}");
        assert!(e.message.contains("nowhere.toml"), "{e}");
        assert!(e.message.contains("relative to this file's folder"), "{e}");
        let p = f.write("b.toml", "extends = 3\n");
        let e = Source::read(&p).unwrap_err();
        assert_eq!((e.line, e.key.as_str()), (1, "extends"), "{e}");
        assert!(e.message.contains("a string"), "{e}");
        let p = f.write("c.toml", "extends = \"a.toml\"\n[time\n");
        let e = Source::read(&p).unwrap_err();
        assert!(e.origin.ends_with("c.toml") && e.line == 2, "{e}");
    }

    #[test]
    fn errors_name_the_file_and_line_that_wrote_the_value() {
        let f = Files::new("errors");
        let bad_base = base().replace("k_psi = 0.04", "k_psi = -0.04");
        let a = f.write("a.toml", &bad_base);
        // A bad value inherited: the base's file and line.
        let p = f.write("b.toml", "extends = \"a.toml\"\nname = \"b\"\n");
        let e = Source::read(&p).unwrap().parse().unwrap_err();
        assert_eq!(e.origin, a.display().to_string(), "{e}");
        assert_eq!(
            (e.line, e.key.as_str()),
            (line_of_text(&bad_base, "k_psi"), "controller.k_psi")
        );
        // A bad value of the file's own: its file and line (a checked value, then a wrong
        // type, then an unknown key).
        f.write("a.toml", &base());
        let own = "extends = \"a.toml\"\n\n[controller]\nk_r = -1.0\n";
        let p = f.write("c.toml", own);
        let e = Source::read(&p).unwrap().parse().unwrap_err();
        assert_eq!(
            (e.origin.as_str(), e.line, e.key.as_str()),
            (p.to_str().unwrap(), 4, "controller.k_r"),
            "{e}"
        );
        let p = f.write(
            "d.toml",
            "extends = \"a.toml\"\n[guidance]\ndelta = \"fifty\"\n",
        );
        let e = Source::read(&p).unwrap().parse().unwrap_err();
        assert_eq!(
            (e.origin.as_str(), e.line, e.key.as_str()),
            (p.to_str().unwrap(), 3, "delta"),
            "{e}"
        );
        assert!(e.message.contains("invalid type"), "{e}");
        let p = f.write(
            "e.toml",
            "extends = \"a.toml\"\n[guidance]\n\ndeltaa = 5.0\n",
        );
        let e = Source::read(&p).unwrap().parse().unwrap_err();
        assert_eq!(
            (e.origin.as_str(), e.line, e.key.as_str()),
            (p.to_str().unwrap(), 4, "deltaa"),
            "{e}"
        );
        // An appended fault: its own file's entry.
        let faulty = format!(
            "{}\n[[faults]]\nkind = \"drop\"\nstart = 1.0\nend = 2.0\nprobability = 0.5\n",
            base()
        );
        f.write("a.toml", &faulty);
        let own = "extends = \"a.toml\"\n\n[[faults]]\nkind = \"drop\"\nstart = 5.0\nend = 4.0\nprobability = 0.5\n";
        let p = f.write("g.toml", own);
        let e = Source::read(&p).unwrap().parse().unwrap_err();
        assert_eq!(e.origin, p.display().to_string(), "{e}");
        assert_eq!(e.line, line_of_text(own, "end"), "{e}");
    }
}
