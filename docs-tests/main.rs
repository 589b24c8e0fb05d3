//! The documentation's links: every relative link of README.md and docs/ reaches a file that
//! exists, every `#anchor` a heading of its file (GitHub's anchors), and every `docs/NAME.md`
//! (with or without an anchor) that the sources and scripts cite names a real file and section.
use std::collections::HashSet;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every file under the folders `dirs`, recursively, sorted.
fn files_under(dirs: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut dirs = dirs.to_vec();
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let p = e.expect("a directory entry").path();
            if p.is_dir() {
                dirs.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The markdown files: README.md and everything under docs/.
fn markdown_files(root: &Path) -> Vec<PathBuf> {
    let mut out = vec![root.join("README.md")];
    out.extend(
        files_under(&[root.join("docs")])
            .into_iter()
            .filter(|p| p.extension().is_some_and(|x| x == "md")),
    );
    out
}

/// The lines outside fenced code blocks, with their numbers (from 1).
fn unfenced(text: &str) -> Vec<(usize, &str)> {
    let mut fenced = false;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            out.push((i + 1, line));
        }
    }
    out
}

/// The text outside fenced code blocks and inline code spans, line by line (line numbers kept).
fn prose_lines(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (i, line) in unfenced(text) {
        // Drop `code spans` (an odd backtick count leaves the rest of the line as is).
        let mut kept = String::new();
        let mut in_code = false;
        for part in line.split('`') {
            if !in_code {
                kept.push_str(part);
            }
            in_code = !in_code;
        }
        out.push((i + 1, kept));
    }
    out
}

/// GitHub's anchor of a heading: lower case, punctuation dropped (letters, digits, spaces, `-`
/// and `_` kept), spaces to `-`; a repeated anchor gets `-1`, `-2`, ...
fn anchors(text: &str) -> HashSet<String> {
    let mut seen = HashSet::new();
    for (_, line) in unfenced(text) {
        let Some(h) = line.strip_prefix('#') else {
            continue;
        };
        let title = h.trim_start_matches('#');
        if !title.starts_with(' ') {
            continue;
        }
        let base: String = title
            .trim()
            .to_lowercase()
            .chars()
            .filter(|c| c.is_alphanumeric() || matches!(c, ' ' | '-' | '_'))
            .map(|c| if c == ' ' { '-' } else { c })
            .collect();
        let mut a = base.clone();
        let mut n = 0;
        while seen.contains(&a) {
            n += 1;
            a = format!("{base}-{n}");
        }
        seen.insert(a);
    }
    seen
}

/// The targets of `[text](target)`, `![alt](target)` and HTML's `src="target"` in one line of
/// prose.
fn link_targets(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("src=\"") {
        let after = &rest[i + 5..];
        let Some(end) = after.find('"') else { break };
        out.push(after[..end].to_string());
        rest = &after[end..];
    }
    rest = line;
    while let Some(i) = rest.find("](") {
        let after = &rest[i + 2..];
        let Some(end) = after.find(')') else { break };
        // A title after the target (`(file "title")`) is not part of it.
        let target = after[..end].split_whitespace().next().unwrap_or("");
        out.push(target.to_string());
        rest = &after[end..];
    }
    out
}

/// What is wrong with `target`, linked from `from` (None: it resolves).
fn check_target(root: &Path, from: &Path, target: &str) -> Option<String> {
    if target.is_empty() {
        return Some("an empty link".into());
    }
    if target.starts_with("http://")
        || target.starts_with("https://")
        || target.starts_with("mailto:")
    {
        return None; // not checked: no network here
    }
    let (path, anchor) = match target.split_once('#') {
        Some((p, a)) => (p, Some(a)),
        None => (target, None),
    };
    let file = if path.is_empty() {
        from.to_path_buf()
    } else if let Some(p) = path.strip_prefix('/') {
        root.join(p)
    } else {
        from.parent().expect("a parent").join(path)
    };
    if !file.exists() {
        return Some(format!("{} does not exist", file.display()));
    }
    let anchor = anchor?;
    if file.extension().is_none_or(|x| x != "md") {
        return Some(format!(
            "#{anchor} into {}, not a markdown file",
            file.display()
        ));
    }
    let text = std::fs::read_to_string(&file).expect("a readable markdown file");
    if anchors(&text).contains(anchor) {
        None
    } else {
        Some(format!("{} has no heading for #{anchor}", file.display()))
    }
}

/// Every broken link of one markdown file, as `FILE:LINE: target: why`.
fn broken_links(root: &Path, file: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(file).expect("a readable markdown file");
    let mut bad = Vec::new();
    for (n, line) in prose_lines(&text) {
        for t in link_targets(&line) {
            if let Some(why) = check_target(root, file, &t) {
                bad.push(format!("{}:{n}: ({t}): {why}", file.display()));
            }
        }
    }
    bad
}

/// `docs/NAME.md` or `docs/NAME.md#anchor` cited anywhere in `text` (code, help texts, scripts).
fn docs_citations(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(i) = rest.find("docs/") {
        // Only where `docs/` starts a path (not `foo-docs/`).
        let before = text.len() - rest.len() + i;
        let starts = before == 0
            || !text[..before]
                .chars()
                .next_back()
                .is_some_and(|c| c.is_alphanumeric() || matches!(c, '-' | '_' | '/' | '.'));
        let tail = &rest[i..];
        let len = tail
            .find(|c: char| !(c.is_alphanumeric() || matches!(c, '/' | '.' | '-' | '_' | '#')))
            .unwrap_or(tail.len());
        let cite = tail[..len].trim_end_matches(['.', '#']);
        if starts && cite.contains(".md") {
            out.push(cite.to_string());
        }
        rest = &rest[i + 5..];
    }
    out
}

#[test]
fn every_link_of_the_readme_and_docs_resolves() {
    let root = root();
    let files = markdown_files(&root);
    assert!(files.len() > 5, "found only {files:?}");
    let mut bad = Vec::new();
    let mut links = 0;
    for f in &files {
        let text = std::fs::read_to_string(f).expect("readable");
        links += prose_lines(&text)
            .iter()
            .map(|(_, l)| link_targets(l).len())
            .sum::<usize>();
        bad.extend(broken_links(&root, f));
    }
    assert!(links > 50, "only {links} links found: the parser lost them");
    assert!(
        bad.is_empty(),
        "{} broken link(s):\n{}",
        bad.len(),
        bad.join("\n")
    );
}

#[test]
fn every_docs_section_the_sources_cite_exists() {
    let root = root();
    let mut files = files_under(&[root.join("src"), root.join("scripts"), root.join("benches")]);
    files.extend(markdown_files(&root));
    let mut bad = Vec::new();
    let mut cites = 0;
    for f in &files {
        let Ok(text) = std::fs::read_to_string(f) else {
            continue; // binary
        };
        for c in docs_citations(&text) {
            cites += 1;
            // Cited from anywhere, a docs/ path is relative to the repository root.
            if let Some(why) = check_target(&root, &root.join("README.md"), &c) {
                bad.push(format!("{}: {c}: {why}", f.display()));
            }
        }
    }
    assert!(
        cites > 20,
        "only {cites} citations found: the scan lost them"
    );
    assert!(
        bad.is_empty(),
        "{} broken citation(s):\n{}",
        bad.len(),
        bad.join("\n")
    );
}

/// The checker itself: a planted broken link, a missing anchor and a link in code are told apart.
#[test]
fn the_checker_finds_what_is_broken() {
    let dir = std::env::temp_dir().join(format!("pcr-docs-test-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("docs")).expect("scratch");
    let text = "# Top\n## A `code` heading (x)\n## Top\n[ok](#top-1) [ok2](#a-code-heading-x) \
                [gone](docs/missing.md) [no anchor](#nowhere) `[in code](nowhere.md)`\n\
                ```\n[fenced](nowhere.md)\n```\n![pic](docs/b.md#sub) <img src=\"docs/no.gif\">\n";
    std::fs::write(dir.join("README.md"), text).expect("write");
    std::fs::write(dir.join("docs/b.md"), "# B\n### Sub\n").expect("write");
    let bad = broken_links(&dir, &dir.join("README.md"));
    assert_eq!(bad.len(), 3, "{bad:?}");
    assert!(bad[0].contains("(docs/missing.md)"), "{bad:?}");
    assert!(bad[1].contains("(#nowhere)"), "{bad:?}");
    assert!(bad[2].contains("(docs/no.gif)"), "{bad:?}");
    assert_eq!(
        docs_citations("see docs/a.md#x, docs/b.md. and my-docs/c.md or docs/results/"),
        vec!["docs/a.md#x", "docs/b.md"]
    );
    std::fs::remove_dir_all(&dir).ok();
}
