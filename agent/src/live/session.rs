//! The server's episodes: each runs on a thread of its own, waits at a gate between high-level
//! steps (Run, Step, Pause), and is stopped when its client goes away.

use std::collections::{HashMap, VecDeque};
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;

/// What the client has asked of an episode.
#[derive(Debug, Default)]
struct Gate {
    running: bool,
    /// Steps the client asked for one at a time and the episode has not taken yet.
    permits: usize,
    stopped: bool,
    /// When the client last asked for anything: a paused episode nobody touches ends.
    touched: Option<Instant>,
}

/// The client's say over one episode, shared by the server and the episode's thread.
#[derive(Debug, Default)]
pub struct Control {
    gate: Mutex<Gate>,
    changed: Condvar,
}

/// What a client may ask of a running episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Command {
    /// Run on to the end.
    Run,
    /// One more high-level step, then wait.
    Step,
    /// Wait after the step under way.
    Pause,
    /// End the episode after the step under way.
    Stop,
}

/// A paused episode with no request for this long ends (a tab left open, a client gone
/// quiet), so that it does not hold a place for ever.
pub const IDLE_LIMIT: Duration = Duration::from_secs(600);

impl Control {
    pub fn new(running: bool) -> Control {
        Control {
            gate: Mutex::new(Gate {
                running,
                touched: Some(Instant::now()),
                ..Gate::default()
            }),
            changed: Condvar::new(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Gate> {
        // A thread that panicked while holding the gate left plain flags behind: still usable.
        self.gate.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn command(&self, c: Command) {
        let mut g = self.lock();
        g.touched = Some(Instant::now());
        match c {
            Command::Run => {
                g.running = true;
                g.permits = 0;
            }
            // While running, the step under way is the one: stop after it.
            Command::Step if g.running => g.running = false,
            Command::Step => g.permits += 1,
            Command::Pause => {
                g.running = false;
                g.permits = 0;
            }
            Command::Stop => g.stopped = true,
        }
        self.changed.notify_all();
    }

    pub fn stop(&self) {
        self.command(Command::Stop);
    }

    pub fn is_stopped(&self) -> bool {
        self.lock().stopped
    }

    /// Called by the episode before each high-level step: goes on when running or when a step
    /// was asked for (taking it), waits otherwise; `Break` once stopped or idle too long.
    pub fn pass(&self) -> ControlFlow<()> {
        let mut g = self.lock();
        loop {
            if g.stopped {
                return ControlFlow::Break(());
            }
            if g.running {
                return ControlFlow::Continue(());
            }
            if g.permits > 0 {
                g.permits -= 1;
                return ControlFlow::Continue(());
            }
            if g.touched.is_some_and(|t| t.elapsed() > IDLE_LIMIT) {
                g.stopped = true;
                return ControlFlow::Break(());
            }
            g = self
                .changed
                .wait_timeout(g, Duration::from_secs(1))
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }
}

/// One running episode as the server keeps it.
pub struct Session {
    pub control: Arc<Control>,
    /// Taken by the event stream that attaches (one per episode).
    pub events: Mutex<Option<mpsc::Receiver<super::events::Event>>>,
}

/// The episodes running now, those ended before their client came for their events, and the
/// folders of those finished (for their viewer links).
pub struct Registry {
    running: Mutex<HashMap<String, Arc<Session>>>,
    /// Ended, their events still unread: found by id until the client attaches or the attach
    /// time is up; they hold no place.
    unattached: Mutex<HashMap<String, Arc<Session>>>,
    finished: Mutex<VecDeque<(String, PathBuf)>>,
    pub capacity: usize,
    next: Mutex<u64>,
}

/// Finished episodes whose viewer the server still offers (their files stay on disk).
const FINISHED_KEPT: usize = 1000;

/// Why an episode was not started.
#[derive(Debug, PartialEq, Eq)]
pub struct Full(pub usize);

impl Registry {
    pub fn new(capacity: usize) -> Registry {
        Registry {
            running: Mutex::new(HashMap::new()),
            unattached: Mutex::new(HashMap::new()),
            finished: Mutex::new(VecDeque::new()),
            capacity,
            next: Mutex::new(0),
        }
    }

    fn running(&self) -> MutexGuard<'_, HashMap<String, Arc<Session>>> {
        self.running.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn finished(&self) -> MutexGuard<'_, VecDeque<(String, PathBuf)>> {
        self.finished.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A new episode's id and session, unless `capacity` run already. Ids are the server's
    /// own (a counter and a random part), never the client's.
    pub fn open(&self, session: impl FnOnce() -> Session) -> Result<(String, Arc<Session>), Full> {
        let mut running = self.running();
        if running.len() >= self.capacity {
            return Err(Full(self.capacity));
        }
        let n = {
            let mut next = self.next.lock().unwrap_or_else(|p| p.into_inner());
            *next += 1;
            *next
        };
        let id = format!("e{n}-{:08x}", random_u32());
        let s = Arc::new(session());
        running.insert(id.clone(), s.clone());
        Ok((id, s))
    }

    fn unattached(&self) -> MutexGuard<'_, HashMap<String, Arc<Session>>> {
        self.unattached.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A running episode, or one ended whose events nobody has read yet.
    pub fn get(&self, id: &str) -> Option<Arc<Session>> {
        let running = self.running().get(id).cloned();
        running.or_else(|| self.unattached().get(id).cloned())
    }

    /// Its events are taken (or given up): an ended episode need not be found any more.
    pub fn attached(&self, id: &str) {
        self.unattached().remove(id);
    }

    /// The episode's log is in `dir`: its viewer may be asked for from now on.
    pub fn finished_in(&self, id: &str, dir: PathBuf) {
        let mut f = self.finished();
        f.push_back((id.to_string(), dir));
        while f.len() > FINISHED_KEPT {
            f.pop_front();
        }
    }

    /// The episode holds no place any more (its thread is ending); if its events were never
    /// taken, it can still be found until they are.
    pub fn close(&self, id: &str) {
        let Some(s) = self.running().remove(id) else {
            return;
        };
        let unread = s.events.lock().map(|e| e.is_some()).unwrap_or(false);
        if unread {
            self.unattached().insert(id.to_string(), s);
        }
    }

    /// The folder of a finished episode.
    pub fn finished_dir(&self, id: &str) -> Option<PathBuf> {
        self.finished()
            .iter()
            .find(|(i, _)| i == id)
            .map(|(_, d)| d.clone())
    }

    pub fn running_count(&self) -> usize {
        self.running().len()
    }

    pub fn finished_count(&self) -> usize {
        self.finished().len()
    }

    /// Stop every episode (the server is ending).
    pub fn stop_all(&self) {
        for s in self.running().values() {
            s.control.stop();
        }
    }
}

/// A random 32 bits from the standard library's per-process hash keys and the clock.
fn random_u32() -> u32 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    h.finish() as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_gate_takes_one_step_per_request_and_runs_when_told() {
        let c = Arc::new(Control::new(false));
        c.command(Command::Step);
        assert_eq!(c.pass(), ControlFlow::Continue(()));
        // No permit left: the next pass waits until someone asks.
        let waiter = {
            let c = c.clone();
            std::thread::spawn(move || c.pass())
        };
        std::thread::sleep(Duration::from_millis(100));
        assert!(!waiter.is_finished());
        c.command(Command::Run);
        assert_eq!(waiter.join().unwrap(), ControlFlow::Continue(()));
        assert_eq!(c.pass(), ControlFlow::Continue(()));
        c.command(Command::Pause);
        let waiter = {
            let c = c.clone();
            std::thread::spawn(move || c.pass())
        };
        std::thread::sleep(Duration::from_millis(100));
        assert!(!waiter.is_finished());
        c.stop();
        assert_eq!(waiter.join().unwrap(), ControlFlow::Break(()));
    }

    #[test]
    fn the_registry_refuses_beyond_its_capacity_and_frees_on_close() {
        let r = Registry::new(2);
        let session = || Session {
            control: Arc::new(Control::new(true)),
            events: Mutex::new(None),
        };
        let (a, sa) = r.open(session).unwrap();
        let (b, _) = r.open(session).unwrap();
        // `a`'s client takes its events.
        sa.events.lock().unwrap().take();
        assert_ne!(a, b);
        assert_eq!(r.open(session).err(), Some(Full(2)));
        r.finished_in(&a, PathBuf::from("/tmp/a"));
        r.close(&a);
        assert!(r.get(&a).is_none() && r.get(&b).is_some());
        assert_eq!(r.finished_dir(&a), Some(PathBuf::from("/tmp/a")));
        let (c, _) = r
            .open(|| Session {
                control: Arc::new(Control::new(true)),
                events: Mutex::new(Some(mpsc::channel(1).1)),
            })
            .unwrap();
        assert_eq!((r.running_count(), r.finished_count()), (2, 1));
        // `c` ends before its client came: no place held, still found until attached.
        r.close(&c);
        assert_eq!(r.running_count(), 1);
        assert!(r.get(&c).is_some());
        r.attached(&c);
        assert!(r.get(&c).is_none());
    }

    #[test]
    fn step_while_running_stops_after_the_step_under_way() {
        let c = Control::new(true);
        c.command(Command::Step);
        let waiter = {
            let c = Arc::new(c);
            let w = c.clone();
            (std::thread::spawn(move || w.pass()), c)
        };
        std::thread::sleep(Duration::from_millis(100));
        assert!(
            !waiter.0.is_finished(),
            "a Step while running took a second step"
        );
        waiter.1.command(Command::Step);
        assert_eq!(waiter.0.join().unwrap(), ControlFlow::Continue(()));
    }
}
