//! The crate's layering (see `src/lib.rs`), checked on resolved paths, not on text.
//!
//! Rooms, in order: `core` < `config` < `io` < `robot` < `sim`, `tools`. A module may import only
//! from its own room or the rooms before it; `sim` and `tools` may not import each other; the
//! binary (`src/bin/fishloc/`) is on top and is not part of the library. The rules:
//!
//! 1. `core` is pure: nothing in it reaches `std::fs`, `std::thread`, `std::net`, `std::process`,
//!    `std::env`, `std::os`, `std::time::SystemTime`, `std::time::Instant`, chrono's `Utc::now` and
//!    `Local::now`, rand's unseeded `thread_rng` and `rng`, the crates cpal, rppal, sd_notify and
//!    signal_hook, or any item of `config`, `io`, `robot`, `sim` or `tools`.
//! 2. No module imports from a room after its own (nor `sim` from `tools` or back).
//! 3. clap only in the binary; sd_notify only in `robot`; cpal only in `robot::audio` and
//!    `tools::transmit`; rppal only in `robot::fins` and `robot::depth`.
//!
//! Items under `#[cfg(test)]` (or `#[cfg(all(test, ..))]`) and `#[test]` functions are exempt from
//! rules 1 and 2, not from rule 3: unit tests in core use the default configuration and the
//! simulator as fixtures.
//!
//! How: every `.rs` file under `src/` is parsed with syn and mapped to its module by following the
//! `mod` declarations from the crate roots (`src/lib.rs`, and each binary: `src/main.rs`,
//! `src/bin/*.rs`, `src/bin/*/main.rs`): `foo.rs` or `foo/mod.rs`, inline `mod x { }`, `#[path]`.
//! A file no root reaches is reported. The checker then collects every path the code names: `use`
//! trees (groups, `self`, renames, globs, also inside function bodies), `extern crate .. as ..`,
//! paths in expressions, types, patterns, trait bounds and impls, `#[derive(..)]` lists,
//! multi-segment attribute paths, and macro invocations' own paths. A macro's arguments are parsed
//! where they are plain Rust: statements, or comma- or semicolon-separated expressions, patterns
//! or types (`vec![..]`, `format!(.., std::fs::read(p)?)`, `assert_eq!`, `matches!`); the rest of
//! a macro's tokens, `macro_rules!` bodies and intra-doc links are out of reach.
//!
//! Each path's first segment is resolved the way rustc does it: `crate`, `self`, `super`, a leading
//! `::` (an extern crate), a name the module brings in with `use` (an alias, followed to what it
//! names), a child module or item of the module, a name brought in by a glob of one of this crate's
//! modules, else an extern crate (so a bare `core::` outside the crate root is the real `core`,
//! while `crate::core` is this crate's room). A path into this crate is then followed through
//! re-exports (`pub use`, globs) module by module: `crate::x::disk::read`, with `pub use std::fs
//! as disk;` in `x`, reaches `std::fs::read`. A rule fails if any step of that chain is forbidden.
//! A glob fails if it could bring in a forbidden item (`use std::time::*;` in core). Names a glob
//! of an extern crate brings in are not followed (`use std::time::*;` then `Instant::now()`: the
//! glob itself is reported). Block scopes are approximated by the module: a `use` inside a
//! function counts for the whole module.
//!
//! Each violation is one line: file:line, the path as written, the chain of paths it resolves to,
//! and the rule it breaks.
// A check of the source, not of the target: the host runs it, and the ARM builds leave out syn.
#![cfg(not(target_arch = "arm"))]

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::path::Path;

use proc_macro2::{Span, TokenStream, TokenTree};
use syn::ext::IdentExt;
use syn::parse::Parser;
use syn::punctuated::Punctuated;
use syn::visit::{self, Visit};

/// The rooms and their order: a module may import a room of a lower rank, or its own room.
const ROOMS: [(&str, u8); 6] = [
    ("core", 0),
    ("config", 1),
    ("io", 2),
    ("robot", 3),
    ("sim", 4),
    ("tools", 4),
];

/// What the core may not reach (rule 1), besides the other rooms, and why.
const CORE_FORBIDDEN: [(&str, &str); 17] = [
    ("std::fs", "files"),
    ("std::thread", "threads"),
    ("std::net", "the network"),
    ("std::process", "processes"),
    ("std::env", "the environment"),
    ("std::time::SystemTime", "clocks"),
    ("std::time::Instant", "clocks"),
    ("chrono::Utc::now", "clocks"),
    ("chrono::Local::now", "clocks"),
    ("std::os", "the operating system"),
    ("rand::thread_rng", "unseeded randomness"),
    ("rand::rng", "unseeded randomness"),
    ("signal_hook", "signals"),
    ("cpal", "devices"),
    ("rppal", "devices"),
    ("sd_notify", "service notification"),
    ("libc", "the operating system"),
];

/// A module's place: whether it is in the library, and its path there (`["robot", "audio"]`).
type Allowed = fn(bool, &[String]) -> bool;

/// Extern crates only some modules may use (rule 3): the crate, where, and the test of where.
const RESTRICTED: [(&str, &str, Allowed); 5] = [
    ("clap", "the binary (src/bin)", |lib, _| !lib),
    ("sd_notify", "robot", |lib, p| lib && under(p, &["robot"])),
    ("cpal", "robot::audio and tools::transmit", |lib, p| {
        lib && (under(p, &["robot", "audio"]) || under(p, &["tools", "transmit"]))
    }),
    ("rppal", "robot::fins and robot::depth", |lib, p| {
        lib && (under(p, &["robot", "fins"]) || under(p, &["robot", "depth"]))
    }),
    ("libc", "robot", |lib, p| lib && under(p, &["robot"])),
];

fn under(path: &[String], prefix: &[&str]) -> bool {
    path.len() >= prefix.len() && path.iter().zip(prefix).all(|(a, b)| a == b)
}

fn rank(room: &str) -> Option<u8> {
    ROOMS.iter().find(|(r, _)| *r == room).map(|&(_, k)| k)
}

// ---------------------------------------------------------------------------------------------
// The model: crates, modules and the paths their code names.

/// A path as written: `::a::b` has `global`.
#[derive(Clone, Debug)]
struct RawPath {
    global: bool,
    segs: Vec<String>,
}

impl RawPath {
    fn join(&self, tail: &[String]) -> RawPath {
        RawPath {
            global: self.global,
            segs: self.segs.iter().chain(tail).cloned().collect(),
        }
    }
}

/// A resolved path: into crate `krate` (`segs` after `crate::`), or, with `krate` None, into the
/// extern crate `segs[0]`.
#[derive(Clone, Debug, PartialEq)]
struct Abs {
    krate: Option<usize>,
    segs: Vec<String>,
}

#[derive(Default)]
struct Module {
    krate: usize,
    path: Vec<String>,
    parent: Option<usize>,
    in_test: bool,
    children: HashMap<String, usize>,
    items: HashSet<String>,
    /// Names brought in by `use` (several if several function bodies bind the same name).
    bindings: HashMap<String, Vec<RawPath>>,
    globs: Vec<RawPath>,
}

struct Occurrence {
    module: usize,
    file: String,
    line: usize,
    path: RawPath,
    glob: bool,
    in_test: bool,
}

#[derive(Default)]
struct Model {
    /// (name, is the library, root module).
    crates: Vec<(String, bool, usize)>,
    modules: Vec<Module>,
    by_path: HashMap<(usize, Vec<String>), usize>,
    occurrences: Vec<Occurrence>,
    reached: HashSet<String>,
    problems: Vec<String>,
}

fn parent_dir(file: &str) -> &str {
    file.rsplit_once('/').map_or("", |(d, _)| d)
}

/// The directory a file's `mod x;` declarations look in.
fn mod_dir(file: &str, is_root: bool) -> String {
    let name = file.rsplit('/').next().unwrap_or(file);
    if is_root || name == "mod.rs" {
        parent_dir(file).to_string()
    } else {
        format!("{}/{}", parent_dir(file), name.trim_end_matches(".rs"))
    }
}

impl Model {
    /// Parses the crate roots among `files` (paths like `src/lib.rs` → source) and every module
    /// they declare. `lib_name` is the library's name as binaries spell it.
    fn load(files: &BTreeMap<String, String>, lib_name: &str) -> Model {
        let mut model = Model::default();
        let mut roots = Vec::new();
        if files.contains_key("src/lib.rs") {
            roots.push(("src/lib.rs".to_string(), lib_name.to_string(), true));
        }
        if files.contains_key("src/main.rs") {
            roots.push(("src/main.rs".to_string(), lib_name.to_string(), false));
        }
        for f in files.keys() {
            if let Some(rest) = f.strip_prefix("src/bin/") {
                match rest.split_once('/') {
                    None => roots.push((f.clone(), rest.trim_end_matches(".rs").to_string(), false)),
                    Some((bin, "main.rs")) => roots.push((f.clone(), bin.to_string(), false)),
                    Some(_) => {}
                }
            }
        }
        for (file, name, is_lib) in roots {
            let krate = model.crates.len();
            let root = model.new_module(krate, Vec::new(), None, false);
            model.crates.push((name, is_lib, root));
            let dir = mod_dir(&file, true);
            model.load_file(files, root, &file, dir);
        }
        for f in files.keys() {
            if f.ends_with(".rs") && !model.reached.contains(f) {
                model.problems.push(format!(
                    "{f}: not reached from any crate root (missing `mod`?), not checked"
                ));
            }
        }
        model
    }

    fn new_module(&mut self, krate: usize, path: Vec<String>, parent: Option<usize>, in_test: bool) -> usize {
        let id = self.modules.len();
        self.by_path.insert((krate, path.clone()), id);
        self.modules.push(Module {
            krate,
            path,
            parent,
            in_test,
            ..Module::default()
        });
        id
    }

    fn load_file(&mut self, files: &BTreeMap<String, String>, module: usize, file: &str, dir: String) {
        self.reached.insert(file.to_string());
        let parsed = match syn::parse_file(&files[file]) {
            Ok(f) => f,
            Err(e) => {
                let line = e.span().start().line;
                return self.problems.push(format!("{file}:{line}: does not parse: {e}"));
            }
        };
        let mut c = Collector {
            model: self,
            files,
            module,
            file: file.to_string(),
            dir,
            inline: false,
            tests: 0,
        };
        for item in &parsed.items {
            c.visit_item(item);
        }
    }
}

/// Walks one module's items, recording its names and the paths it uses; child modules get their
/// own collector.
struct Collector<'a> {
    model: &'a mut Model,
    files: &'a BTreeMap<String, String>,
    module: usize,
    file: String,
    /// Where `mod x;` looks for `x.rs` and `x/mod.rs`.
    dir: String,
    /// Inside an inline `mod x { }`.
    inline: bool,
    /// Depth of `#[cfg(test)]` / `#[test]` items around the current node.
    tests: usize,
}

fn ident(i: &syn::Ident) -> String {
    i.unraw().to_string()
}

/// Whether an attribute makes its item test-only: `#[test]`, `#[cfg(test)]`, `#[cfg(all(test, ..))]`.
fn is_test_attr(attr: &syn::Attribute) -> bool {
    fn cfg_test(meta: &syn::Meta) -> bool {
        match meta {
            syn::Meta::Path(p) => p.is_ident("test"),
            syn::Meta::List(l) if l.path.is_ident("all") => l
                .parse_args_with(Punctuated::<syn::Meta, syn::Token![,]>::parse_terminated)
                .is_ok_and(|metas| metas.iter().any(cfg_test)),
            _ => false,
        }
    }
    attr.path().is_ident("test") || (attr.path().is_ident("cfg") && attr.parse_args().is_ok_and(|m| cfg_test(&m)))
}

fn item_attrs(item: &syn::Item) -> &[syn::Attribute] {
    use syn::Item::*;
    match item {
        Const(i) => &i.attrs,
        Enum(i) => &i.attrs,
        ExternCrate(i) => &i.attrs,
        Fn(i) => &i.attrs,
        ForeignMod(i) => &i.attrs,
        Impl(i) => &i.attrs,
        Macro(i) => &i.attrs,
        Mod(i) => &i.attrs,
        Static(i) => &i.attrs,
        Struct(i) => &i.attrs,
        Trait(i) => &i.attrs,
        TraitAlias(i) => &i.attrs,
        Type(i) => &i.attrs,
        Union(i) => &i.attrs,
        Use(i) => &i.attrs,
        _ => &[],
    }
}

fn item_name(item: &syn::Item) -> Option<String> {
    use syn::Item::*;
    let i = match item {
        Const(i) => &i.ident,
        Enum(i) => &i.ident,
        Fn(i) => &i.sig.ident,
        Static(i) => &i.ident,
        Struct(i) => &i.ident,
        Trait(i) => &i.ident,
        TraitAlias(i) => &i.ident,
        Type(i) => &i.ident,
        Union(i) => &i.ident,
        _ => return None,
    };
    Some(ident(i))
}

/// Splits a macro's tokens at top-level commas and semicolons.
fn split_top_level(tokens: TokenStream) -> Vec<TokenStream> {
    let mut pieces = vec![Vec::new()];
    for tt in tokens {
        match &tt {
            TokenTree::Punct(p) if p.as_char() == ',' || p.as_char() == ';' => pieces.push(Vec::new()),
            _ => pieces.last_mut().expect("never empty").push(tt),
        }
    }
    pieces
        .into_iter()
        .filter(|p| !p.is_empty())
        .map(TokenStream::from_iter)
        .collect()
}

impl Collector<'_> {
    fn in_test(&self) -> bool {
        self.tests > 0 || self.model.modules[self.module].in_test
    }

    fn record(&mut self, path: RawPath, glob: bool, span: Span) {
        let occ = Occurrence {
            module: self.module,
            file: self.file.clone(),
            line: span.start().line,
            path,
            glob,
            in_test: self.in_test(),
        };
        self.model.occurrences.push(occ);
    }

    fn bind(&mut self, name: String, target: RawPath) {
        let bindings = &mut self.model.modules[self.module].bindings;
        bindings.entry(name).or_default().push(target);
    }

    /// Flattens a `use` tree: each leaf is a binding and a recorded path.
    fn use_tree(&mut self, tree: &syn::UseTree, mut prefix: RawPath) {
        match tree {
            syn::UseTree::Path(p) => {
                prefix.segs.push(ident(&p.ident));
                self.use_tree(&p.tree, prefix);
            }
            syn::UseTree::Name(n) => {
                let (name, full) = if n.ident == "self" {
                    (prefix.segs.last().cloned().unwrap_or_default(), prefix)
                } else {
                    (ident(&n.ident), prefix.join(&[ident(&n.ident)]))
                };
                self.bind(name, full.clone());
                self.record(full, false, n.ident.span());
            }
            syn::UseTree::Rename(r) => {
                let full = if r.ident == "self" {
                    prefix
                } else {
                    prefix.join(&[ident(&r.ident)])
                };
                if r.rename != "_" {
                    self.bind(ident(&r.rename), full.clone());
                }
                self.record(full, false, r.ident.span());
            }
            syn::UseTree::Glob(g) => {
                self.model.modules[self.module].globs.push(prefix.clone());
                self.record(prefix, true, g.star_token.spans[0]);
            }
            syn::UseTree::Group(g) => {
                for t in &g.items {
                    self.use_tree(t, prefix.clone());
                }
            }
        }
    }

    fn child_module(&mut self, m: &syn::ItemMod) {
        let name = ident(&m.ident);
        let (krate, mut path) = {
            let here = &self.model.modules[self.module];
            (here.krate, here.path.clone())
        };
        path.push(name.clone());
        let in_test = self.in_test();
        let id = self.model.new_module(krate, path, Some(self.module), in_test);
        self.model.modules[self.module].children.insert(name.clone(), id);
        let dir = format!("{}/{name}", self.dir);
        if let Some((_, items)) = &m.content {
            let mut c = Collector {
                model: &mut *self.model,
                files: self.files,
                module: id,
                file: self.file.clone(),
                dir,
                inline: true,
                tests: 0,
            };
            for item in items {
                c.visit_item(item);
            }
            return;
        }
        let path_attr = m
            .attrs
            .iter()
            .find(|a| a.path().is_ident("path"))
            .and_then(|a| match &a.meta {
                syn::Meta::NameValue(syn::MetaNameValue {
                    value:
                        syn::Expr::Lit(syn::ExprLit {
                            lit: syn::Lit::Str(s), ..
                        }),
                    ..
                }) => Some(s.value()),
                _ => None,
            });
        let candidates = match path_attr {
            Some(p) if self.inline => vec![format!("{}/{p}", self.dir)],
            Some(p) => vec![format!("{}/{p}", parent_dir(&self.file))],
            None => vec![format!("{dir}.rs"), format!("{dir}/mod.rs")],
        };
        match candidates.iter().find(|f| self.files.contains_key(*f)) {
            Some(file) => {
                let dir = mod_dir(file, false);
                self.model.load_file(self.files, id, file, dir);
            }
            None => {
                let line = m.ident.span().start().line;
                let msg = format!("{}:{line}: `mod {name};`: none of {candidates:?} exists", self.file);
                self.model.problems.push(msg);
            }
        }
    }

    /// An expression or type path, `<T as Trait>::x` included; `<T>::x` is only its type.
    fn qualified(&mut self, qself: &Option<syn::QSelf>, path: &syn::Path) {
        match qself {
            Some(q) if q.position == 0 => {
                self.visit_type(&q.ty);
                for seg in &path.segments {
                    self.visit_path_arguments(&seg.arguments);
                }
            }
            Some(q) => {
                self.visit_type(&q.ty);
                self.visit_path(path);
            }
            None => self.visit_path(path),
        }
    }
}

impl<'ast> Visit<'ast> for Collector<'_> {
    fn visit_item(&mut self, item: &'ast syn::Item) {
        let test = item_attrs(item).iter().any(is_test_attr);
        self.tests += usize::from(test);
        match item {
            syn::Item::Mod(m) => self.child_module(m),
            syn::Item::Use(u) => self.use_tree(
                &u.tree,
                RawPath {
                    global: u.leading_colon.is_some(),
                    segs: Vec::new(),
                },
            ),
            syn::Item::ExternCrate(e) if e.ident != "self" => {
                let name = e.rename.as_ref().map_or(&e.ident, |(_, r)| r);
                let target = RawPath {
                    global: true,
                    segs: vec![ident(&e.ident)],
                };
                self.bind(ident(name), target.clone());
                self.record(target, false, e.ident.span());
            }
            _ => {
                if let Some(name) = item_name(item) {
                    self.model.modules[self.module].items.insert(name);
                }
                visit::visit_item(self, item);
            }
        }
        self.tests -= usize::from(test);
    }

    fn visit_impl_item(&mut self, item: &'ast syn::ImplItem) {
        let attrs: &[syn::Attribute] = match item {
            syn::ImplItem::Const(i) => &i.attrs,
            syn::ImplItem::Fn(i) => &i.attrs,
            syn::ImplItem::Type(i) => &i.attrs,
            syn::ImplItem::Macro(i) => &i.attrs,
            _ => &[],
        };
        let test = attrs.iter().any(is_test_attr);
        self.tests += usize::from(test);
        visit::visit_impl_item(self, item);
        self.tests -= usize::from(test);
    }

    fn visit_path(&mut self, path: &'ast syn::Path) {
        let segs: Vec<String> = path.segments.iter().map(|s| ident(&s.ident)).collect();
        if let Some(first) = path.segments.first().filter(|s| s.ident != "Self") {
            self.record(
                RawPath {
                    global: path.leading_colon.is_some(),
                    segs,
                },
                false,
                first.ident.span(),
            );
        }
        visit::visit_path(self, path);
    }

    fn visit_expr_path(&mut self, e: &'ast syn::ExprPath) {
        self.qualified(&e.qself, &e.path);
    }

    fn visit_type_path(&mut self, t: &'ast syn::TypePath) {
        self.qualified(&t.qself, &t.path);
    }

    /// `pub(in path)` names no dependency.
    fn visit_visibility(&mut self, _: &'ast syn::Visibility) {}

    fn visit_attribute(&mut self, attr: &'ast syn::Attribute) {
        if attr.path().is_ident("derive") {
            if let Ok(paths) = attr.parse_args_with(Punctuated::<syn::Path, syn::Token![,]>::parse_terminated) {
                paths.iter().for_each(|p| self.visit_path(p));
            }
        } else if attr.path().segments.len() > 1 {
            self.visit_path(attr.path());
        }
    }

    fn visit_macro(&mut self, mac: &'ast syn::Macro) {
        self.visit_path(&mac.path);
        if mac.path.is_ident("macro_rules") {
            return;
        }
        if let Ok(stmts) = syn::Block::parse_within.parse2(mac.tokens.clone()) {
            return stmts.iter().for_each(|s| self.visit_stmt(s));
        }
        for piece in split_top_level(mac.tokens.clone()) {
            if let Ok(e) = syn::parse2::<syn::Expr>(piece.clone()) {
                self.visit_expr(&e);
            } else if let Ok(p) = syn::Pat::parse_multi_with_leading_vert.parse2(piece.clone()) {
                self.visit_pat(&p);
            } else if let Ok(t) = syn::parse2::<syn::Type>(piece) {
                self.visit_type(&t);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Resolution.

/// (module, name) pairs being resolved, so that `use log;` or a glob cycle ends.
type Seen = Vec<(usize, String)>;

fn with(seen: &Seen, module: usize, name: &str) -> Seen {
    let mut s = seen.clone();
    s.push((module, name.to_string()));
    s
}

/// `here`, then each chain (without a repeated first step).
fn prepend(here: Abs, chains: Vec<Vec<Abs>>) -> Vec<Vec<Abs>> {
    if chains.is_empty() {
        return vec![vec![here]];
    }
    let with_here = |mut c: Vec<Abs>| {
        if c.first() != Some(&here) {
            c.insert(0, here.clone());
        }
        c
    };
    chains.into_iter().map(with_here).collect()
}

impl Model {
    /// Every chain of resolved paths that `raw`, written in `module`, can stand for: its first
    /// segment resolved, then followed through re-exports.
    fn resolve(&self, module: usize, raw: &RawPath, seen: &Seen) -> Vec<Vec<Abs>> {
        let segs = &raw.segs;
        if segs.is_empty() || seen.len() > 40 {
            return Vec::new();
        }
        if raw.global {
            return self.external(module, segs, seen);
        }
        match segs[0].as_str() {
            "crate" => self.canon(self.crates[self.modules[module].krate].2, &segs[1..], seen),
            "self" => self.canon(module, &segs[1..], seen),
            "super" => {
                let mut cur = module;
                let supers = segs.iter().take_while(|s| *s == "super").count();
                for _ in 0..supers {
                    match self.modules[cur].parent {
                        Some(p) => cur = p,
                        None => return Vec::new(),
                    }
                }
                self.canon(cur, &segs[supers..], seen)
            }
            name => {
                let m = &self.modules[module];
                if let Some(targets) = m
                    .bindings
                    .get(name)
                    .filter(|_| !seen.contains(&(module, name.to_string())))
                {
                    let seen = with(seen, module, name);
                    return targets
                        .iter()
                        .flat_map(|t| self.resolve(module, &t.join(&segs[1..]), &seen))
                        .collect();
                }
                if m.children.contains_key(name) || m.items.contains(name) {
                    return self.canon(module, segs, seen);
                }
                if let Some(g) = self.glob_defining(module, name, seen) {
                    return self.canon(g, segs, seen);
                }
                self.external(module, segs, seen)
            }
        }
    }

    /// A path whose first segment is an extern crate (the library itself, seen from a binary).
    fn external(&self, module: usize, segs: &[String], seen: &Seen) -> Vec<Vec<Abs>> {
        let from_bin = !self.crates[self.modules[module].krate].1;
        match self
            .crates
            .iter()
            .find(|(name, lib, _)| *lib && from_bin && *name == segs[0])
        {
            Some(&(_, _, root)) => self.canon(root, &segs[1..], seen),
            None => vec![vec![Abs {
                krate: None,
                segs: segs.to_vec(),
            }]],
        }
    }

    /// `rest` inside `module`, followed through the modules it names and their re-exports.
    fn canon(&self, module: usize, rest: &[String], seen: &Seen) -> Vec<Vec<Abs>> {
        let start = &self.modules[module];
        let here = Abs {
            krate: Some(start.krate),
            segs: start.path.iter().chain(rest).cloned().collect(),
        };
        let mut cur = module;
        for (i, s) in rest.iter().enumerate() {
            let m = &self.modules[cur];
            if let Some(&child) = m.children.get(s) {
                cur = child;
                continue;
            }
            if let Some(targets) = m.bindings.get(s).filter(|_| !seen.contains(&(cur, s.clone()))) {
                let seen = with(seen, cur, s);
                let chains = targets
                    .iter()
                    .flat_map(|t| self.resolve(cur, &t.join(&rest[i + 1..]), &seen))
                    .collect();
                return prepend(here, chains);
            }
            if !m.items.contains(s) {
                if let Some(g) = self.glob_defining(cur, s, seen) {
                    return prepend(here, self.canon(g, &rest[i..], seen));
                }
            }
            break;
        }
        vec![vec![here]]
    }

    /// A module of this crate that one of `module`'s globs imports and that defines `name`.
    fn glob_defining(&self, module: usize, name: &str, seen: &Seen) -> Option<usize> {
        if seen.contains(&(module, "*".to_string())) {
            return None;
        }
        let seen = with(seen, module, "*");
        self.modules[module].globs.iter().find_map(|g| {
            let chains = self.resolve(module, g, &seen);
            let target = chains.iter().filter_map(|c| c.last()).find_map(|abs| {
                abs.krate
                    .and_then(|k| self.by_path.get(&(k, abs.segs.clone())).copied())
            })?;
            let m = &self.modules[target];
            let defines = m.children.contains_key(name) || m.items.contains(name) || m.bindings.contains_key(name);
            (target != module && (defines || self.glob_defining(target, name, &seen).is_some())).then_some(target)
        })
    }

    fn show(&self, abs: &Abs, glob: bool) -> String {
        let mut s = match abs.krate {
            Some(k) if !self.crates[k].1 => format!("crate({} binary)", self.crates[k].0),
            Some(_) => "crate".to_string(),
            None => String::new(),
        };
        for seg in &abs.segs {
            if !s.is_empty() {
                s.push_str("::");
            }
            s.push_str(seg);
        }
        if glob {
            s.push_str("::*");
        }
        s
    }
}

// ---------------------------------------------------------------------------------------------
// The rules.

/// What the check found: violations, then problems with the tree itself (unparsable or
/// unreachable files), one line each.
#[derive(Debug, Default)]
struct Findings {
    violations: Vec<String>,
    problems: Vec<String>,
}

/// Whether `abs` (a glob base if `glob`) reaches `forbidden`.
fn reaches(abs: &[String], forbidden: &[&str], glob: bool) -> bool {
    let common = abs.iter().zip(forbidden).take_while(|(a, f)| a == *f).count();
    common == forbidden.len() || (glob && common == abs.len())
}

fn rules(model: &Model, occ: &Occurrence, chain: &[Abs]) -> Vec<String> {
    let m = &model.modules[occ.module];
    let (_, is_lib, _) = model.crates[m.krate];
    let room = if is_lib {
        m.path.first().map(String::as_str).filter(|r| rank(r).is_some())
    } else {
        None
    };
    let mut found = Vec::new();
    for abs in chain {
        match abs.krate {
            None => {
                if room == Some("core") && !occ.in_test {
                    for (forbidden, why) in CORE_FORBIDDEN {
                        if reaches(&abs.segs, &forbidden.split("::").collect::<Vec<_>>(), occ.glob) {
                            found.push(format!("rule 1: core is pure, no {why} ({forbidden})"));
                        }
                    }
                }
                for (krate, where_, allowed) in RESTRICTED {
                    if abs.segs[0] == krate && !allowed(is_lib, &m.path) {
                        found.push(format!("rule 3: {krate} only in {where_}"));
                    }
                }
            }
            Some(k) if model.crates[k].1 => {
                let Some(from) = room.filter(|_| !occ.in_test) else {
                    continue;
                };
                let targets: Vec<&str> = match abs.segs.first() {
                    Some(t) => ROOMS.iter().map(|r| r.0).filter(|r| r == t).collect(),
                    None if occ.glob => ROOMS.iter().map(|r| r.0).collect(),
                    None => Vec::new(),
                };
                for to in targets {
                    if from == "core" && to != "core" {
                        found.push(format!("rule 1: core imports nothing else of this crate ({to})"));
                    } else if from != to && rank(to) >= rank(from) {
                        found.push(format!("rule 2: {from} may not import from {to}"));
                    }
                }
            }
            Some(_) => {}
        }
    }
    found.dedup();
    found
}

fn check(files: &BTreeMap<String, String>, lib_name: &str) -> Findings {
    check_model(&Model::load(files, lib_name))
}

fn check_model(model: &Model) -> Findings {
    let mut violations = BTreeSet::new();
    for occ in &model.occurrences {
        for chain in model.resolve(occ.module, &occ.path, &Vec::new()) {
            let broken = rules(model, occ, &chain);
            if broken.is_empty() {
                continue;
            }
            let written = format!(
                "{}{}{}",
                if occ.path.global { "::" } else { "" },
                occ.path.segs.join("::"),
                if occ.glob { "::*" } else { "" }
            );
            let resolved: Vec<String> = chain.iter().map(|a| model.show(a, occ.glob)).collect();
            let line = format!(
                "{}:{}: `{written}` → {}: {}",
                occ.file,
                occ.line,
                resolved.join(" → "),
                broken.join("; ")
            );
            violations.insert((occ.file.clone(), occ.line, line));
        }
    }
    Findings {
        violations: violations.into_iter().map(|v| v.2).collect(),
        problems: model.problems.clone(),
    }
}

// ---------------------------------------------------------------------------------------------
// The real crate.

fn read_tree(root: &Path, dir: &Path, out: &mut BTreeMap<String, String>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            read_tree(root, &path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let rel = path
                .strip_prefix(root)
                .expect("under the root")
                .to_string_lossy()
                .replace('\\', "/");
            let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            out.insert(rel, text);
        }
    }
}

#[test]
fn the_crate_is_layered() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = BTreeMap::new();
    read_tree(root, &root.join("src"), &mut files);
    let lib_name = env!("CARGO_PKG_NAME").replace('-', "_");
    let model = Model::load(&files, &lib_name);
    let findings = check_model(&model);
    let lib_root = model.crates.iter().find(|c| c.1).expect("src/lib.rs").2;
    let mut problems = findings.problems;
    for name in model.modules[lib_root].children.keys() {
        if rank(name).is_none() {
            problems.push(format!(
                "src/lib.rs: module `{name}` is in no room; add it to ROOMS in tests/layering.rs"
            ));
        }
    }
    assert!(
        model.occurrences.len() > 1000,
        "too few paths found: is the checker reading src/?"
    );

    let mut report = String::new();
    for (title, lines) in [("layering violations", &findings.violations), ("problems", &problems)] {
        if !lines.is_empty() {
            report.push_str(&format!(
                "\n{} {title} (rules: tests/layering.rs, rooms: src/lib.rs):\n",
                lines.len()
            ));
            lines.iter().for_each(|l| report.push_str(&format!("  {l}\n")));
        }
    }
    assert!(report.is_empty(), "{report}");
}

// ---------------------------------------------------------------------------------------------
// The checker's own tests: small crates in memory.

mod checker {
    use super::*;

    /// A crate of `files`, with the `mod` declarations they need added to `src/lib.rs` and the
    /// `mod.rs` files (appended, so the given files' line numbers hold).
    fn krate(files: &[(&str, &str)]) -> BTreeMap<String, String> {
        let mut out: BTreeMap<String, String> = files.iter().map(|(p, s)| (p.to_string(), s.to_string())).collect();
        out.entry("src/lib.rs".into()).or_default();
        for (path, _) in files {
            let Some(rel) = path
                .strip_prefix("src/")
                .filter(|r| !r.starts_with("bin/") && *r != "lib.rs")
            else {
                continue;
            };
            let rel = rel.trim_end_matches(".rs").trim_end_matches("/mod");
            let comps: Vec<&str> = rel.split('/').collect();
            for i in 0..comps.len() {
                let parent = match i {
                    0 => "src/lib.rs".to_string(),
                    _ if out.contains_key(&format!("src/{}.rs", comps[..i].join("/"))) => {
                        format!("src/{}.rs", comps[..i].join("/"))
                    }
                    _ => format!("src/{}/mod.rs", comps[..i].join("/")),
                };
                let text = out.entry(parent).or_default();
                let decl = format!("pub mod {};", comps[i]);
                if !text.contains(&decl) {
                    text.push_str(&format!("\n{decl}\n"));
                }
            }
        }
        out
    }

    fn violations(files: &[(&str, &str)]) -> Vec<String> {
        let findings = check(&krate(files), "fishloc");
        assert!(findings.problems.is_empty(), "{:?}", findings.problems);
        findings.violations
    }

    const CORE: &str = "src/core/report.rs";

    /// Spellings that must be caught: (file, source, line of the violation, what its report shows).
    #[rustfmt::skip]
    const CAUGHT: &[(&str, &str, usize, &str)] = &[
        (CORE, "use std::fs;", 1, "`std::fs` → std::fs: rule 1: core is pure, no files"),
        (CORE, "use std::{fs};", 1, "→ std::fs: rule 1"),
        (CORE, "use std::{self as s};\nfn f() { s::fs::read(0); }", 2, "`s::fs::read` → std::fs::read: rule 1"),
        (CORE, "use std as s;\nfn f() { s::fs::read(0); }", 2, "`s::fs::read` → std::fs::read: rule 1"),
        (CORE, "extern crate std as s;\nfn f() { s::process::exit(1) }", 2, "→ std::process::exit: rule 1"),
        (CORE, "fn f() {\n    ::std::fs::read(0);\n}", 2, "`::std::fs::read` → std::fs::read: rule 1"),
        (CORE, "fn f() { std::time::Instant::now(); }", 1, "→ std::time::Instant::now: rule 1"),
        (CORE, "use std::time::*;", 1, "→ std::time::*: rule 1"),
        (CORE, "fn f() -> String { std::env::var(0).unwrap() }", 1, "→ std::env::var: rule 1"),
        (CORE, "fn f(_: std::net::TcpStream) {}", 1, "→ std::net::TcpStream: rule 1"),
        (CORE, "fn f(v: Vec<std::fs::File>) {}", 1, "→ std::fs::File: rule 1"),
        (CORE, "fn f<T: std::fs::Foo>() {}", 1, "→ std::fs::Foo: rule 1"),
        (CORE, "fn f() { use std::thread; thread::spawn(|| ()); }", 1, "→ std::thread::spawn: rule 1"),
        (CORE, "fn f() {\n    let v = vec![std::thread::current()];\n}", 2, "→ std::thread::current"),
        (CORE, "fn f() {\n    log::info!(\"{:?}\", std::time::SystemTime::now());\n}", 2, "SystemTime::now"),
        (CORE, "#[derive(sd_notify::Foo)]\nstruct S;", 1, "→ sd_notify::Foo: rule 1"),
        (CORE, "use chrono::Utc;\nfn f() { Utc::now(); }", 2, "→ chrono::Utc::now: rule 1: core is pure, no clocks"),
        (CORE, "fn f() { let _ = rand::thread_rng(); }", 1, "→ rand::thread_rng: rule 1"),
        (CORE, "use std::os::unix::fs::MetadataExt;", 1, "→ std::os::unix::fs::MetadataExt: rule 1"),
        (CORE, "fn f() { signal_hook::flag::register(0, 0); }", 1, "→ signal_hook::flag::register: rule 1"),
        (CORE, "use crate::config::Config;", 1, "→ crate::config::Config: rule 1: core imports nothing"),
        (CORE, "fn f() { super::super::robot::daemon::run(); }", 1, "→ crate::robot::daemon::run: rule 1"),
        (CORE, "use crate::robot::*;", 1, "→ crate::robot::*: rule 1"),
        (CORE, "use crate::*;", 1, "→ crate::*: rule 1"),
        ("src/core/signal/chirp.rs", "use super::super::super::io::wav;", 1, "→ crate::io::wav: rule 1"),
        ("src/tools/plot.rs", "fn f() { crate::sim::x(); }", 1, "→ crate::sim::x: rule 2: tools may not"),
        ("src/sim/tank.rs", "use crate::tools::plot;", 1, "rule 2: sim may not import from tools"),
        ("src/config/mod.rs", "use crate::io::wav;", 1, "rule 2: config may not import from io"),
        ("src/robot/daemon.rs", "use super::super::sim::source;", 1, "→ crate::sim::source: rule 2"),
        ("src/io/wav.rs", "fn f() -> crate::robot::Clock { todo!() }", 1, "→ crate::robot::Clock: rule 2"),
        ("src/robot/daemon.rs", "use clap::Parser;", 1, "rule 3: clap only in the binary"),
        ("src/sim/tank.rs", "fn f() { sd_notify::notify(&[]); }", 1, "rule 3: sd_notify only in robot"),
        ("src/bin/fishloc/main.rs", "fn main() { sd_notify::notify(&[]); }", 1, "rule 3: sd_notify"),
        ("src/robot/fins.rs", "use cpal as audio;\nfn f(_: audio::Device) {}", 2, "→ cpal::Device: rule 3"),
        ("src/tools/plot.rs", "use rppal::gpio::Gpio;", 1, "rule 3: rppal only in robot::fins"),
        ("src/robot/daemon.rs", "use rppal::i2c::I2c;", 1, "rule 3: rppal only in robot::fins and robot::depth"),
        // Tests are exempt from rules 1 and 2, not from rule 3.
        ("src/robot/clock.rs", "#[cfg(test)]\nmod tests {\n    use cpal::Device;\n}", 3, "rule 3: cpal"),
    ];

    /// Spellings that must pass: (file, source).
    #[rustfmt::skip]
    const ALLOWED: &[(&str, &str)] = &[
        (CORE, "use std::time::Duration;\nfn f(_: core::time::Duration) -> f64 { core::f64::consts::PI }"),
        (CORE, "pub use core::fmt::Debug;\nfn f() -> core::cell::Cell<u8> { todo!() }"),
        (CORE, "fn f(fs: f64) -> f64 { let thread = fs * 2.0; thread }"),
        (CORE, "use rand::SeedableRng;\nuse chrono::Utc;\nfn f(t: chrono::DateTime<Utc>) {}"),
        (CORE, "use super::geometry::Tank;\nuse crate::core::signal::chirp::Chirp;"),
        (CORE, "#[cfg(test)]\nmod tests {\n    use crate::config::Config;\n    use std::time::Instant;\n}"),
        (CORE, "#[test]\nfn t() { crate::sim::tank::render(); }"),
        (CORE, "#[cfg(all(test, unix))]\nfn u() { std::fs::read(0); }"),
        ("src/sim/tank.rs", "fn f(t: crate::core::geometry::Tank) {}\nuse crate::robot::audio::AudioSource;"),
        ("src/tools/transmit/playback.rs", "use cpal::traits::DeviceTrait;\nuse crate::robot::clock::Clock;"),
        ("src/robot/audio/alsa.rs", "use cpal::Device;\nuse crate::io::wav::read;"),
        ("src/robot/fins/gpio.rs", "use rppal::gpio::Gpio;"),
        ("src/robot/depth/i2c.rs", "use rppal::i2c::I2c;"),
        ("src/robot/notify.rs", "fn f() { sd_notify::notify(&[]); }"),
        ("src/bin/fishloc/main.rs", "use clap::Parser;\nuse fishloc::sim::tank;\nfn main() {}"),
    ];

    #[test]
    fn forbidden_spellings_are_caught() {
        for &(file, source, line, shows) in CAUGHT {
            let v = violations(&[(file, source)]);
            let at = format!("{file}:{line}: ");
            assert!(
                v.iter().any(|l| l.starts_with(&at) && l.contains(shows)),
                "{source:?} in {file}: expected a violation at line {line} showing {shows:?}, got {v:#?}"
            );
        }
        // One name of a group, not the other.
        let v = violations(&[(CORE, "use std::time::{Duration, Instant};")]);
        assert!(
            v.len() == 1 && v[0].contains("`std::time::Instant` → std::time::Instant: rule 1"),
            "{v:#?}"
        );
    }

    #[test]
    fn allowed_spellings_pass() {
        for &(file, source) in ALLOWED {
            let v = violations(&[(file, source)]);
            assert!(v.is_empty(), "{source:?} in {file}: expected no violation, got {v:#?}");
        }
        let v = violations(&[
            ("src/config/mod.rs", "pub use crate::core::geometry::Tank;"),
            ("src/io/wav.rs", "use crate::config::Tank;"),
            ("src/bin/fishloc/main.rs", "mod tools;\nfn main() { tools::run(); }"),
            (
                "src/bin/fishloc/tools.rs",
                "pub fn run() { fishloc::tools::plot::x(); }",
            ),
        ]);
        assert!(v.is_empty(), "{v:#?}");
    }

    #[test]
    fn re_exports_are_followed() {
        let x = ("src/x.rs", "pub use std::fs as disk;");
        let v = violations(&[x, (CORE, "fn f() { crate::x::disk::read(0); }")]);
        assert!(
            v.iter().any(|l| l.starts_with("src/core/report.rs:1: ")
                && l.contains("`crate::x::disk::read` → crate::x::disk::read → std::fs::read: rule 1")),
            "{v:#?}"
        );
        // Through a glob and a second module, used by an alias.
        let v = violations(&[
            ("src/x.rs", "pub use crate::y::*;"),
            ("src/y.rs", "pub use ::std::fs as disk;"),
            (CORE, "use crate::x::disk;\nfn f() { disk::read(0); }"),
        ]);
        assert!(
            v.iter()
                .any(|l| l.starts_with("src/core/report.rs:2: ") && l.contains("→ std::fs::read")),
            "{v:#?}"
        );
        // A room's re-export of a later room is caught where it is used, too.
        let v = violations(&[
            ("src/robot/audio.rs", "pub use crate::sim::tank as t;"),
            ("src/sim/tank.rs", "pub struct Tank;"),
            ("src/tools/plot.rs", "fn f(_: crate::robot::audio::t::Tank) {}"),
        ]);
        let reexport = "→ crate::sim::tank::Tank: rule 2: tools may not import from sim";
        assert!(
            v.iter()
                .any(|l| l.starts_with("src/tools/plot.rs:1: ") && l.contains(reexport)),
            "{v:#?}"
        );
    }

    #[test]
    fn modules_are_found_in_every_layout() {
        let files: BTreeMap<String, String> = [
            ("src/lib.rs", "pub mod core;"),
            (
                "src/core/mod.rs",
                "pub mod inline {\n    pub mod deep;\n}\n#[path = \"odd_name.rs\"]\npub mod odd;",
            ),
            ("src/core/inline/deep.rs", "use std::fs;"),
            ("src/core/odd_name.rs", "use std::thread;"),
            ("src/core/orphan.rs", ""),
        ]
        .iter()
        .map(|(p, s)| (p.to_string(), s.to_string()))
        .collect();
        let model = Model::load(&files, "fishloc");
        let findings = check_model(&model);
        assert_eq!(findings.problems.len(), 1, "{:?}", findings.problems);
        assert!(findings.problems[0].starts_with("src/core/orphan.rs: not reached"));
        let v = &findings.violations;
        assert!(
            v.iter()
                .any(|l| l.starts_with("src/core/inline/deep.rs:1: ") && l.contains("std::fs")),
            "{v:#?}"
        );
        assert!(
            v.iter()
                .any(|l| l.starts_with("src/core/odd_name.rs:1: ") && l.contains("std::thread")),
            "{v:#?}"
        );
        // At the crate root, `core` is the room; in a module, the extern crate.
        let raw = |s: &str| RawPath {
            global: false,
            segs: s.split("::").map(String::from).collect(),
        };
        let root = model.crates[0].2;
        let core_mod = model.by_path[&(0, vec!["core".to_string()])];
        let at_root = model.resolve(root, &raw("core::inline"), &Vec::new());
        assert_eq!(at_root[0].last().unwrap().krate, Some(0));
        let in_core = model.resolve(core_mod, &raw("core::fmt"), &Vec::new());
        assert_eq!(in_core[0].last().unwrap().krate, None);
    }
}
