//! Writing a set of files into a folder all or nothing: each file under a temporary name, then a
//! swap in which the files they replace become backups, `summary.json` goes last and any failure
//! rolls back; temporaries that dead processes left are removed, and the interrupt handler
//! removes this process's own (see [`crate::interrupt`]).

use crate::error::{Error, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

/// How to write one file of a set.
pub type FileWriter<'a> = Box<dyn FnOnce(&mut dyn Write) -> std::io::Result<()> + 'a>;

/// The file a reader takes as the mark of a complete result set: renamed into place last.
pub const LAST: &str = "summary.json";

/// This process's temporaries that exist now: the interrupt handler removes them. A temporary is
/// created, and a swap runs from its first backup to its last rename or rollback, only while this
/// is held, so a handler that holds it never sees a swap half done.
static PENDING: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn pending() -> MutexGuard<'static, Vec<PathBuf>> {
    PENDING.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Removes this process's temporaries; returns the lock so that nothing more is written before
/// the process exits. For the interrupt handler.
pub fn abandon() -> MutexGuard<'static, Vec<PathBuf>> {
    let mut p = pending();
    for t in p.drain(..) {
        let _ = std::fs::remove_file(t);
    }
    p
}

/// `.NAME.tmp-PID`, `.NAME.old-PID`.
fn temporary(dir: &Path, name: &str, kind: &str) -> PathBuf {
    dir.join(format!(".{name}.{kind}-{}", std::process::id()))
}

/// The process id of a temporary or backup this module names, if `file` is one.
fn owner(file: &str) -> Option<u32> {
    let rest = file.strip_prefix('.')?;
    let (_, pid) = rest.rsplit_once(".tmp-").or_else(|| rest.rsplit_once(".old-"))?;
    pid.parse().ok()
}

/// Whether process `pid` is running (on Linux, by /proc; elsewhere every process counts as alive,
/// so nothing is removed that might be in use).
fn alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.join("self").exists() || proc.join(pid.to_string()).exists()
}

/// Removes the temporaries and backups in `dir` of processes that are no longer running: a run
/// that was killed outright leaves them. Returns how many were removed.
pub fn remove_stale(dir: &Path) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else { return 0 };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(pid) = owner(&name)
            && pid != std::process::id()
            && !alive(pid)
            && std::fs::remove_file(e.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// Creates `dir` if needed; an existing path that is not a folder is an error that says so.
pub fn ensure_folder(dir: &Path) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::NotAFolder { path: dir.to_path_buf() });
    }
    std::fs::create_dir_all(dir).map_err(|source| Error::Write { path: dir.to_path_buf(), source })
}

/// A file this process is writing in a folder under a temporary name (`.NAME.tmp-PID`): the
/// interrupt handler removes it, and so does dropping it unless a [`write_set_staged`] swap has
/// put it in place. For a result file written while the run goes (lanes.csv, a chunk at a time)
/// and for scratch files (the metric columns a run's statistics are read back from).
pub struct Temporary {
    path: PathBuf,
    file: Option<BufWriter<File>>,
}

impl Temporary {
    /// Creates `dir/.NAME.tmp-PID` (`dir` must exist).
    pub fn create(dir: &Path, name: &str) -> Result<Temporary> {
        let path = temporary(dir, name, "tmp");
        let mut p = pending();
        let f = File::create(&path).map_err(|source| Error::Write { path: path.clone(), source })?;
        p.push(path.clone());
        Ok(Temporary { path, file: Some(BufWriter::with_capacity(1 << 20, f)) })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The file to append to (an error once [`Temporary::finish`] has closed it).
    pub fn writer(&mut self) -> std::io::Result<&mut BufWriter<File>> {
        self.file.as_mut().ok_or_else(|| std::io::Error::other("the file is already closed"))
    }

    /// Takes the open file out (for a writer that owns what it writes to: lanes.parquet's), to be
    /// given back with [`Temporary::restore_file`] before [`Temporary::finish`].
    pub fn take_file(&mut self) -> Result<BufWriter<File>> {
        self.file.take().ok_or_else(|| Error::Internal { what: format!("{} is already closed", self.path.display()) })
    }

    pub fn restore_file(&mut self, file: BufWriter<File>) {
        self.file = Some(file);
    }

    /// Flushes and closes the file, synced to disk.
    pub fn finish(&mut self) -> Result<()> {
        let wrap = |source| Error::Write { path: self.path.clone(), source };
        if let Some(w) = self.file.take() {
            w.into_inner().map_err(|e| wrap(e.into_error()))?.sync_all().map_err(wrap)?;
        }
        Ok(())
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        self.file = None;
        let mut p = pending();
        if let Some(i) = p.iter().position(|t| *t == self.path) {
            p.swap_remove(i);
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Writes `files` into `dir` and, in the same swap, removes the files named in `replaces` that the
/// set does not hold (a run owns its result files: an earlier run's traces or report must not
/// stay beside the new summary). All or nothing: on any failure the folder is as it was.
pub fn write_set(dir: &Path, files: Vec<(String, FileWriter)>, replaces: &[&str]) -> Result<()> {
    write_set_staged(dir, files, Vec::new(), replaces)
}

/// [`write_set`] with files already written under their temporary names (`staged`, each
/// [`Temporary::create`]d in `dir` with its result name and finished): they take part in the swap
/// like the others.
pub fn write_set_staged(
    dir: &Path,
    files: Vec<(String, FileWriter)>,
    mut staged: Vec<(String, Temporary)>,
    replaces: &[&str],
) -> Result<()> {
    ensure_folder(dir)?;
    remove_stale(dir);
    for (name, t) in &mut staged {
        t.finish()?;
        if t.path != temporary(dir, name, "tmp") {
            return Err(Error::Internal { what: format!("{name} was staged outside {}", dir.display()) });
        }
    }
    let mut names: Vec<String> = files.iter().map(|(n, _)| n.clone()).collect();
    let mut ours: Vec<PathBuf> = names.iter().map(|n| temporary(dir, n, "tmp")).collect();
    let result = write_temporaries(files, &ours).and_then(|()| {
        names.extend(staged.iter().map(|(n, _)| n.clone()));
        ours.extend(staged.iter().map(|(_, t)| t.path.clone()));
        swap(dir, &names, &ours, replaces)
    });
    // this call's temporaries only: another thread may be writing its own set
    let mut p = pending();
    p.retain(|t| !ours.contains(t));
    for t in ours {
        let _ = std::fs::remove_file(t);
    }
    result
}

/// Writes every file to its temporary path (`tmp`, in `files` order).
fn write_temporaries(files: Vec<(String, FileWriter)>, tmp: &[PathBuf]) -> Result<()> {
    for ((_, write), t) in files.into_iter().zip(tmp) {
        let wrap = |source| Error::Write { path: t.clone(), source };
        let f = {
            let mut p = pending();
            p.push(t.clone());
            File::create(t).map_err(wrap)?
        };
        let mut w = BufWriter::with_capacity(1 << 20, f);
        write(&mut w).map_err(wrap)?;
        w.into_inner().map_err(|e| wrap(e.into_error()))?.sync_all().map_err(wrap)?;
    }
    Ok(())
}

/// Moves the files being replaced to backups (summary.json first, so no reader takes the folder
/// for a complete set meanwhile), renames the temporaries into place (summary.json last) and
/// removes the backups; on a failure, puts everything back.
fn swap(dir: &Path, names: &[String], tmp: &[PathBuf], replaces: &[&str]) -> Result<()> {
    // held throughout: the interrupt handler waits until the swap is done or rolled back
    let _held = pending();
    // (backup, the file it came from)
    let mut backups: Vec<(PathBuf, PathBuf)> = Vec::new();
    let mut old: Vec<&str> = names.iter().map(String::as_str).chain(replaces.iter().copied()).collect();
    old.sort_by_key(|n| (*n != LAST, *n));
    old.dedup();
    let mut order: Vec<usize> = (0..names.len()).collect();
    order.sort_by_key(|&i| names[i] == LAST);
    let mut placed: Vec<PathBuf> = Vec::new();
    let done = (|| -> Result<()> {
        for name in old {
            let dest = dir.join(name);
            if dest.is_dir() {
                return Err(Error::Write {
                    path: dest.clone(),
                    source: std::io::Error::other("a folder is in the way of this result file"),
                });
            }
            if dest.exists() {
                let backup = temporary(dir, name, "old");
                std::fs::rename(&dest, &backup).map_err(|source| Error::Write { path: dest.clone(), source })?;
                backups.push((backup, dest));
            }
        }
        for i in order {
            let dest = dir.join(&names[i]);
            std::fs::rename(&tmp[i], &dest).map_err(|source| Error::Write { path: dest.clone(), source })?;
            placed.push(dest);
        }
        Ok(())
    })();
    match done {
        Ok(()) => {
            for (backup, _) in backups {
                let _ = std::fs::remove_file(backup);
            }
            Ok(())
        }
        Err(e) => {
            for dest in placed {
                let _ = std::fs::remove_file(dest);
            }
            for (backup, original) in backups.into_iter().rev() {
                let _ = std::fs::rename(backup, original);
            }
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn owners_of_temporaries_and_backups() {
        assert_eq!(owner(".lanes.csv.tmp-123"), Some(123));
        assert_eq!(owner(".summary.json.old-7"), Some(7));
        assert_eq!(owner("lanes.csv"), None);
        assert_eq!(owner(".lanes.csv.tmp-x"), None);
        assert_eq!(owner("lanes.csv.tmp-12"), None);
    }
}
