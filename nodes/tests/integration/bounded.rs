//! Every process a test starts runs for a bounded time: one that runs past [`LIMIT`] (or
//! whose output is still held open that long) is killed and its test fails with what it
//! printed, so a hang is a failure that says where it hung, never a test run that never ends.
//! A [`Started`] process has its output read from the moment it is started, and processes
//! awaited together ([`finish_all`]) are awaited at once: a launcher waiting for another host's
//! must never wait on a pipe the test has not read.

use std::io::Read;
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The longest any one process of a test may run (the slowest take about two minutes on a
/// busy two-core machine).
pub const LIMIT: Duration = Duration::from_secs(600);

/// `output` and `wait_with_output`, bounded by [`LIMIT`].
pub trait Bounded {
    fn finish(self) -> std::io::Result<Output>;
}

/// `spawn`, its output read from the start.
pub trait Start {
    fn start(self) -> Started;
}

impl Start for &mut Command {
    fn start(self) -> Started {
        self.spawn().expect("the process starts").into()
    }
}

impl Bounded for &mut Command {
    /// `Command::output`: stdin closed, stdout and stderr captured.
    fn finish(self) -> std::io::Result<Output> {
        self.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?
            .finish()
    }
}

impl Bounded for Child {
    fn finish(self) -> std::io::Result<Output> {
        Ok(Started::from(self).finish())
    }
}

/// `wait_with_output` of every process at once, bounded by [`LIMIT`] from now.
pub fn finish_all(started: impl IntoIterator<Item = Started>) -> Vec<Output> {
    let deadline = Instant::now() + LIMIT;
    let mut started: Vec<Started> = started.into_iter().collect();
    started.iter_mut().map(|s| s.finish_by(deadline)).collect()
}

/// A started process whose output is being read; killed if dropped while it runs (a test that
/// fails midway leaves no launcher holding the test run's output open).
pub struct Started {
    child: Child,
    stdout: Option<JoinHandle<Vec<u8>>>,
    stderr: Option<JoinHandle<Vec<u8>>>,
}

fn drain(pipe: Option<impl Read + Send + 'static>) -> Option<JoinHandle<Vec<u8>>> {
    pipe.map(|mut p| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            let _ = p.read_to_end(&mut bytes);
            bytes
        })
    })
}

/// What a reader read, if it reached the end of its pipe before `deadline`.
fn read_by(reader: &mut Option<JoinHandle<Vec<u8>>>, deadline: Instant) -> Option<Vec<u8>> {
    while reader.as_ref().is_some_and(|r| !r.is_finished()) {
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Some(
        reader
            .take()
            .and_then(|r| r.join().ok())
            .unwrap_or_default(),
    )
}

impl From<Child> for Started {
    fn from(mut child: Child) -> Self {
        let (stdout, stderr) = (drain(child.stdout.take()), drain(child.stderr.take()));
        Self {
            child,
            stdout,
            stderr,
        }
    }
}

impl Started {
    /// SIGKILL.
    /// The process's pid.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Whether it has not exited yet.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
    }

    /// `wait_with_output`, bounded by [`LIMIT`].
    pub fn finish(mut self) -> Output {
        self.finish_by(Instant::now() + LIMIT)
    }

    fn exited_by(&mut self, deadline: Instant) -> Option<ExitStatus> {
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn finish_by(&mut self, deadline: Instant) -> Output {
        let status = self.exited_by(deadline);
        let stdout = read_by(&mut self.stdout, deadline);
        let stderr = read_by(&mut self.stderr, deadline);
        match (status, stdout, stderr) {
            (Some(status), Some(stdout), Some(stderr)) => Output {
                status,
                stdout,
                stderr,
            },
            (status, stdout, stderr) => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                let soon = Instant::now() + Duration::from_secs(5);
                let text =
                    |read: Option<Vec<u8>>, reader: &mut Option<JoinHandle<Vec<u8>>>| match read
                        .or_else(|| read_by(reader, soon))
                    {
                        Some(b) => String::from_utf8_lossy(&b).into_owned(),
                        None => "(held open by another process)".into(),
                    };
                let (out, err) = (
                    text(stdout, &mut self.stdout),
                    text(stderr, &mut self.stderr),
                );
                let what = match status {
                    Some(_) => "exited, but its output was still held open",
                    None => "was still running",
                };
                panic!(
                    "process {} {what} after {} s and was killed; its stderr:\n{err}\nits \
                     stdout:\n{out}",
                    self.child.id(),
                    LIMIT.as_secs(),
                );
            }
        }
    }
}

impl Drop for Started {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
