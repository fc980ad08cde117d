use super::*;
use std::collections::BTreeMap;
use std::fs;

/// Every file under `dir` (relative path -> bytes).
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(base: &Path, d: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().to_string_lossy().into_owned();
                out.insert(rel, fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn scratch() -> cleanup::ScratchDir {
    cleanup::ScratchDir::new("svaf-publish-test").unwrap()
}

/// The new set: two replaced files, one new file, one file in a new folder; and one retired.
fn new_set(d: &Path) -> (Vec<PathBuf>, Vec<(PathBuf, Vec<u8>)>, Vec<PathBuf>) {
    let files = vec![
        (d.join("a.json"), b"new a".to_vec()),
        (d.join("b.png"), b"new b".to_vec()),
        (d.join("c.npy"), b"new c".to_vec()),
        (d.join("sub/deeper/d.csv"), b"new d".to_vec()),
    ];
    let dests = files.iter().map(|(p, _)| p.clone()).collect();
    (dests, files, vec![d.join("pattern.png")])
}

fn old_set(d: &Path) {
    fs::write(d.join("a.json"), b"old a").unwrap();
    fs::write(d.join("b.png"), b"old b").unwrap();
    fs::write(d.join("pattern.png"), b"old optional").unwrap();
    fs::write(d.join("notes.txt"), b"not ours").unwrap();
}

#[test]
fn a_failed_rename_at_any_step_leaves_the_previous_set() {
    let s = scratch();
    let d = s.path();
    old_set(d);
    let before = snapshot(d);
    // Count the renames of a successful run on a copy of the same state.
    let c = scratch();
    old_set(c.path());
    let (dests, files, retire) = new_set(c.path());
    let mut total = 0;
    Outputs::prepare(&dests, true)
        .unwrap()
        .publish_with(files, &retire, &mut |a, b| {
            total += 1;
            fs::rename(a, b)
        })
        .unwrap();
    // 2 set-asides + 2 replacements + 1 new file + 1 new folder + 1 retired file.
    assert_eq!(total, 7);
    for fail_at in 0..total {
        let (dests, files, retire) = new_set(d);
        let out = Outputs::prepare(&dests, true).unwrap();
        let mut n = 0;
        let err = out
            .publish_with(files, &retire, &mut |a, b| {
                n += 1;
                if n == fail_at + 1 {
                    return Err(std::io::Error::other("injected failure"));
                }
                fs::rename(a, b)
            })
            .unwrap_err();
        assert!(err.to_string().contains("injected failure"), "{err}");
        assert_eq!(snapshot(d), before, "rename {fail_at} failed");
        let left: Vec<_> = fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left.len(), 4, "staging left behind: {left:?}");
    }
    let (dests, files, retire) = new_set(d);
    Outputs::prepare(&dests, true)
        .unwrap()
        .publish(files, &retire)
        .unwrap();
    let after = snapshot(d);
    assert_eq!(after["a.json"], b"new a");
    assert_eq!(after["sub/deeper/d.csv"], b"new d");
    assert_eq!(after["notes.txt"], b"not ours");
    assert!(!after.contains_key("pattern.png"));
    assert_eq!(after.len(), 5);
}

#[test]
fn prepare_checks_every_destination_before_the_work() {
    let s = scratch();
    let d = s.path();
    fs::write(d.join("exists.json"), b"1").unwrap();
    fs::create_dir(d.join("folder.png")).unwrap();
    fs::write(d.join("plain"), b"a file").unwrap();
    let e = Outputs::prepare(&[d.join("new.json"), d.join("exists.json")], false).unwrap_err();
    assert!(matches!(e, PublishError::Exists { ref path } if path.ends_with("exists.json")));
    let e = Outputs::prepare(&[d.join("folder.png")], true).unwrap_err();
    assert!(matches!(e, PublishError::IsFolder { .. }), "{e}");
    let e = Outputs::prepare(&[d.join("plain/sub/x.json")], true).unwrap_err();
    assert!(
        matches!(e, PublishError::NotAFolder { ref blocker, .. } if blocker.ends_with("plain")),
        "{e}"
    );
    assert!(e.to_string().contains("plain"), "{e}");
    // A failed check leaves no staging folder; a good one has one until published.
    assert_eq!(fs::read_dir(d).unwrap().count(), 3);
    let out = Outputs::prepare(&[d.join("x/y/z.json")], false).unwrap();
    assert_eq!(out.staging_folders().len(), 1);
    assert!(out.staging_folders()[0].starts_with(d));
    assert_eq!(fs::read_dir(d).unwrap().count(), 4);
    drop(out);
    assert_eq!(fs::read_dir(d).unwrap().count(), 3);
}

#[test]
fn publish_refuses_a_file_that_appeared_during_the_work() {
    let s = scratch();
    let d = s.path();
    let out = Outputs::prepare(&[d.join("a"), d.join("b")], false).unwrap();
    fs::write(d.join("b"), b"someone else's").unwrap();
    let e = out
        .publish(
            vec![(d.join("a"), b"1".to_vec()), (d.join("b"), b"2".to_vec())],
            &[],
        )
        .unwrap_err();
    assert!(matches!(e, PublishError::Appeared { .. }), "{e}");
    assert_eq!(snapshot(d).len(), 1);
    assert_eq!(fs::read(d.join("b")).unwrap(), b"someone else's");
}

#[test]
fn an_output_that_is_or_contains_an_input_is_refused() {
    let s = scratch();
    let d = s.path();
    fs::create_dir(d.join("scene")).unwrap();
    fs::write(d.join("scene/texture.png"), b"x").unwrap();
    let input = d.join("scene/texture.png");
    for out in [
        d.to_path_buf(),
        d.join("scene"),
        d.join("scene/texture.png"),
    ] {
        let e = refuse_inputs(&out, &[&input]).unwrap_err();
        assert!(matches!(e, PublishError::IsInput { .. }), "{e}");
    }
    // Through a `..` detour too.
    let detour = d.join("scene/../scene");
    assert!(refuse_inputs(&detour, &[&input]).is_err());
    assert!(refuse_inputs(&d.join("out"), &[&input]).is_ok());
    assert!(refuse_inputs(&d.join("scene/other.png"), &[&input]).is_ok());
}

#[test]
fn interrupt_cleanup_lists_staging_and_scratch_folders_while_they_live() {
    let s = scratch();
    let listed = |p: &Path| cleanup::lock().iter().any(|(_, q)| q == p);
    assert!(listed(s.path()));
    let out = Outputs::prepare(&[s.path().join("a")], false).unwrap();
    let stage = out.staging_folders()[0].to_path_buf();
    assert!(listed(&stage));
    out.publish(vec![(s.path().join("a"), b"1".to_vec())], &[])
        .unwrap();
    assert!(!listed(&stage) && !stage.exists());
    let p = s.path().to_path_buf();
    drop(s);
    assert!(!listed(&p) && !p.exists());
}

#[test]
fn a_new_folder_appears_whole_or_not_at_all() {
    let s = scratch();
    let dest = s.path().join("a/b/replay");
    let nf = NewFolder::begin(&dest).unwrap();
    fs::write(nf.path().join("x.png"), b"x").unwrap();
    assert!(!s.path().join("a").exists());
    drop(nf);
    assert_eq!(fs::read_dir(s.path()).unwrap().count(), 0);
    let nf = NewFolder::begin(&dest).unwrap();
    fs::write(nf.path().join("x.png"), b"x").unwrap();
    nf.finish().unwrap();
    assert_eq!(fs::read(dest.join("x.png")).unwrap(), b"x");
    assert_eq!(fs::read_dir(s.path()).unwrap().count(), 1);
    assert!(matches!(
        NewFolder::begin(&dest),
        Err(PublishError::Exists { .. })
    ));
}
