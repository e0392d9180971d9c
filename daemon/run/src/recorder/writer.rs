//! The writer thread: the only owner of the `mcap::Writer`, fed over a bounded channel.
//!
//! A dedicated OS thread rather than a tokio task because every MCAP write is blocking file
//! I/O plus zstd compression; on a runtime worker it would stall the realizations scheduled
//! there. The channel is a tokio `mpsc`, so async senders await its capacity (backpressure)
//! while this thread waits on it. The wait is also on the flush deadline: once the oldest
//! message not yet on disk is `flush_interval` old, the writer closes the chunk and fsyncs,
//! so a crash loses at most about that much, whatever the producers are doing. That wait
//! runs on a current-thread runtime with only a timer, owned by this thread.
//!
//! The writer also stamps every message's log time, on the recording's run clock
//! ([`RunClock`]) as it writes it: log times then never decrease in file order, whichever
//! task sent what first.

use super::topics::{STREAMS, Stream};
use super::{RecorderError, RecordingSummary, RunClock, Shared};
use mcap::records::{MessageHeader, Metadata};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot};

/// Messages of one stream, encoded by the sender so that encoding runs in parallel on the
/// callers' tasks and the writer thread only copies bytes into chunks.
pub(crate) struct Batch {
    pub stream: Stream,
    /// The message bodies, back to back.
    pub data: Vec<u8>,
    /// Per message: its rig time (ns), recorded as the publish time, and the end of its body
    /// in `data`. The log time is the writer's (see the module doc).
    pub messages: Vec<(u64, usize)>,
}

impl Batch {
    pub fn new(stream: Stream) -> Self {
        Batch {
            stream,
            data: Vec::new(),
            messages: Vec::new(),
        }
    }

    /// Marks the bytes appended since the previous message as one message of rig time
    /// `rig_time` (ns).
    pub fn end_message(&mut self, rig_time: u64) {
        self.messages.push((rig_time, self.data.len()));
    }

    pub fn latest(&self) -> u64 {
        self.messages.iter().map(|m| m.0).max().unwrap_or(0)
    }
}

/// What the `mcap::Writer` writes into: the recording's buffered file, or a test double.
pub(crate) trait Sink: Write + Seek + Send + 'static {
    /// Flushes what is buffered and closes, reporting the error that a `Drop` would swallow.
    fn close(self) -> std::io::Result<()>;
}

impl Sink for BufWriter<File> {
    fn close(self) -> std::io::Result<()> {
        self.into_inner().map(drop).map_err(|e| e.into_error())
    }
}

pub(crate) enum Command {
    Batch(Batch),
    Flush(oneshot::Sender<Result<(), RecorderError>>),
    Finish(oneshot::Sender<Result<RecordingSummary, RecorderError>>),
    /// Test only: stop as a crashed process would, leaving the file without its summary.
    #[cfg(test)]
    Abandon(oneshot::Sender<()>),
}

/// How the writer's wait on its channel ended.
enum Ending {
    /// `finish` (or a test's abandon) closed the file; what is still queued is refused.
    Closed,
    /// Every handle was dropped without `finish`.
    Dropped,
}

/// Waits until `deadline`, or for ever without one.
async fn sleep_until(deadline: Option<Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(tokio::time::Instant::from_std(d)).await,
        None => std::future::pending().await,
    }
}

/// The first error, kept whole for the first `flush`/`finish` that asks, then as text.
enum Failure {
    None,
    Pending(RecorderError),
    Reported(String),
}

pub(crate) struct WriterThread<W: Sink> {
    pub shared: Arc<Shared>,
    pub mcap: Option<mcap::Writer<W>>,
    /// A second handle on the recording's file, for `fsync`: the `mcap::Writer` does not lend
    /// out its sink. `None` for in-memory sinks in tests.
    pub sync: Option<File>,
    pub rx: mpsc::Receiver<Command>,
    channels: [Option<u16>; STREAMS],
    sequences: [u32; STREAMS],
    failure: Failure,
    written: u64,
    clock: RunClock,
    /// The last log time stamped, ns on the run clock.
    last_log_time: u64,
    flush_interval: Option<Duration>,
    /// When the oldest message not yet flushed was written.
    dirty_since: Option<Instant>,
    timed_flushes: u64,
}

impl<W: Sink> WriterThread<W> {
    pub fn new(
        shared: Arc<Shared>,
        mcap: mcap::Writer<W>,
        sync: Option<File>,
        rx: mpsc::Receiver<Command>,
        clock: RunClock,
        flush_interval: Option<Duration>,
    ) -> Self {
        WriterThread {
            clock,
            last_log_time: clock.origin_unix_ns,
            flush_interval,
            dirty_since: None,
            timed_flushes: 0,
            shared,
            mcap: Some(mcap),
            sync,
            rx,
            channels: [None; STREAMS],
            sequences: [0; STREAMS],
            failure: Failure::None,
            written: 0,
        }
    }

    pub fn run(mut self, timer: &tokio::runtime::Runtime) {
        match timer.block_on(self.serve()) {
            Ending::Closed => self.drain(),
            Ending::Dropped => {
                // A caller bug (or a panic) the docs warn about. Finishing here still leaves
                // a complete file rather than a recovery job.
                tracing::warn!(
                    path = %self.shared.path.display(),
                    "every recorder handle was dropped without finish(); finishing the recording now"
                );
                if let Err(e) = self.finish() {
                    tracing::error!(
                        path = %self.shared.path.display(),
                        "cannot finish the recording: {}",
                        super::with_causes(&e)
                    );
                }
            }
        }
    }

    /// When the next timed flush is due: `flush_interval` after the oldest unflushed write.
    fn flush_due(&self) -> Option<Instant> {
        Some(self.dirty_since? + self.flush_interval?)
    }

    async fn serve(&mut self) -> Ending {
        loop {
            let due = self.flush_due();
            let cmd = tokio::select! {
                // The deadline first, so that a writer that is never idle still flushes in time.
                biased;
                () = sleep_until(due) => {
                    self.timed_flush();
                    continue;
                }
                cmd = self.rx.recv() => cmd,
            };
            let Some(cmd) = cmd else {
                return Ending::Dropped;
            };
            for parked in super::Recorder::take_log_overflow(&self.shared) {
                self.write_batch(parked);
            }
            match cmd {
                Command::Batch(batch) => self.write_batch(batch),
                Command::Flush(reply) => {
                    let _ = reply.send(self.flush());
                }
                Command::Finish(reply) => {
                    let result = self.finish();
                    // Closed before the reply, so that every send that starts after `finish`
                    // returned fails at once, in the sender, instead of being queued.
                    self.rx.close();
                    let _ = reply.send(result);
                    return Ending::Closed;
                }
                #[cfg(test)]
                Command::Abandon(reply) => {
                    if let Some(mcap) = self.mcap.take() {
                        // `into_inner` skips the summary that `Drop` would write; dropping the
                        // sink then hands the OS what it buffered, as a killed process does.
                        drop(mcap.into_inner());
                    }
                    // The fsync handle shares the file's lock: closed too before the reply,
                    // or recovery could still find the file in use, as after a real kill.
                    self.sync = None;
                    self.shared.finished.store(true, Ordering::Release);
                    self.rx.close();
                    let _ = reply.send(());
                    return Ending::Closed;
                }
            }
        }
    }

    /// The flush by time: as a step boundary's, but an error is kept for the next
    /// `flush`/`finish` to return, since nobody waits on this one.
    fn timed_flush(&mut self) {
        self.dirty_since = None;
        if !matches!(self.failure, Failure::None) || self.mcap.is_none() {
            return;
        }
        if let Err(e) = self.sync_to_disk() {
            self.fail(e);
        } else {
            self.timed_flushes += 1;
        }
    }

    /// Closes the open chunk (so a reader can stream up to here), flushes the BufWriter and
    /// fsyncs.
    fn sync_to_disk(&mut self) -> Result<(), RecorderError> {
        let Some(mcap) = self.mcap.as_mut() else {
            return Err(RecorderError::Finished {
                path: self.shared.path.clone(),
            });
        };
        if let Err(e) = mcap.flush() {
            return Err(self.mcap_error(e));
        }
        if let Some(file) = &self.sync
            && let Err(e) = file.sync_data()
        {
            return Err(self.io_error(e));
        }
        self.dirty_since = None;
        Ok(())
    }

    fn fail(&mut self, error: RecorderError) {
        if matches!(self.failure, Failure::None) {
            tracing::error!(
                path = %self.shared.path.display(),
                "recording failed, messages from now on are dropped: {}",
                super::with_causes(&error)
            );
            self.shared.failed.store(true, Ordering::Release);
            self.failure = Failure::Pending(error);
        }
    }

    /// The kept error, whole the first time.
    fn take_failure(&mut self) -> Option<RecorderError> {
        match std::mem::replace(&mut self.failure, Failure::None) {
            Failure::None => None,
            Failure::Pending(e) => {
                self.failure = Failure::Reported(super::with_causes(&e));
                Some(e)
            }
            Failure::Reported(message) => {
                self.failure = Failure::Reported(message.clone());
                Some(RecorderError::Failed {
                    path: self.shared.path.clone(),
                    message,
                })
            }
        }
    }

    fn mcap_error(&self, source: mcap::McapError) -> RecorderError {
        RecorderError::Mcap {
            path: self.shared.path.clone(),
            source,
        }
    }

    fn io_error(&self, source: std::io::Error) -> RecorderError {
        RecorderError::Io {
            path: self.shared.path.clone(),
            source,
        }
    }

    fn channel(&mut self, stream: Stream) -> Result<u16, mcap::McapError> {
        let i = stream.index();
        if let Some(id) = self.channels[i] {
            return Ok(id);
        }
        let mcap = self
            .mcap
            .as_mut()
            .ok_or(mcap::McapError::AttemptedWriteAfterFailure)?;
        let spec = stream.spec();
        let schema = mcap.add_schema(spec.schema_name, spec.schema_encoding, &spec.schema_data)?;
        let id = mcap.add_channel(schema, spec.topic, spec.message_encoding, &BTreeMap::new())?;
        self.channels[i] = Some(id);
        Ok(id)
    }

    fn write_batch(&mut self, batch: Batch) {
        let result = match self.failure {
            Failure::None => self.try_write_batch(&batch),
            _ => Err(mcap::McapError::AttemptedWriteAfterFailure),
        };
        if let Err(e) = result {
            // The batch that failed counts as lost whole: some of it may sit in a chunk that
            // will never be closed.
            let n = batch.messages.len() as u64;
            self.shared
                .dropped_after_close
                .fetch_add(n, Ordering::Relaxed);
            if matches!(self.failure, Failure::None) {
                let e = self.mcap_error(e);
                self.fail(e);
            }
        }
    }

    fn try_write_batch(&mut self, batch: &Batch) -> Result<(), mcap::McapError> {
        let channel_id = self.channel(batch.stream)?;
        let i = batch.stream.index();
        let mcap = self
            .mcap
            .as_mut()
            .ok_or(mcap::McapError::AttemptedWriteAfterFailure)?;
        // One stamp per batch: its messages were handed over together.
        let log_time = self.clock.now_ns().max(self.last_log_time);
        self.last_log_time = log_time;
        if self.dirty_since.is_none() && !batch.messages.is_empty() {
            self.dirty_since = Some(Instant::now());
        }
        let mut start = 0;
        for &(rig_time, end) in &batch.messages {
            let header = MessageHeader {
                channel_id,
                sequence: self.sequences[i],
                log_time,
                publish_time: rig_time,
            };
            mcap.write_to_known_channel(&header, &batch.data[start..end])?;
            self.sequences[i] = self.sequences[i].wrapping_add(1);
            self.written += 1;
            start = end;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), RecorderError> {
        if let Some(e) = self.take_failure() {
            return Err(e);
        }
        if let Err(e) = self.sync_to_disk() {
            if matches!(e, RecorderError::Finished { .. }) {
                return Err(e);
            }
            self.fail(e);
            return Err(self.take_failure().expect("just failed"));
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<RecordingSummary, RecorderError> {
        let Some(mut mcap) = self.mcap.take() else {
            return Err(RecorderError::Finished {
                path: self.shared.path.clone(),
            });
        };
        self.shared.finished.store(true, Ordering::Release);
        if let Some(e) = self.take_failure() {
            // Skip `Drop`'s own attempt at a summary on a writer that already failed.
            drop(mcap.into_inner());
            return Err(e);
        }
        let dropped_log_events = self.shared.dropped_log_events.load(Ordering::Relaxed);
        let end = Metadata {
            name: "run_end".into(),
            metadata: BTreeMap::from([
                ("finished_unix_ns".to_string(), super::unix_ns().to_string()),
                ("messages".to_string(), self.written.to_string()),
                (
                    "dropped_log_events".to_string(),
                    dropped_log_events.to_string(),
                ),
                ("timed_flushes".to_string(), self.timed_flushes.to_string()),
            ]),
        };
        let summary = mcap.write_metadata(&end).and_then(|()| mcap.finish());
        let summary = match summary {
            Ok(s) => s,
            Err(e) => {
                drop(mcap.into_inner());
                return Err(self.mcap_error(e));
            }
        };
        mcap.into_inner().close().map_err(|e| self.io_error(e))?;
        if let Some(file) = self.sync.take() {
            file.sync_all().map_err(|e| self.io_error(e))?;
        }
        if dropped_log_events > 0 {
            tracing::warn!(
                path = %self.shared.path.display(),
                dropped_log_events,
                "some /log events were dropped because the recorder's channel was full"
            );
        }
        let bytes = std::fs::metadata(&self.shared.path)
            .map(|m| m.len())
            .unwrap_or(0);
        Ok(RecordingSummary {
            path: self.shared.path.clone(),
            messages: summary
                .stats
                .map(|s| s.message_count)
                .unwrap_or(self.written),
            bytes,
        })
    }

    /// After the file is closed and the channel with it (other handles' sends fail from
    /// then on), answers and counts what was queued behind the finish.
    fn drain(&mut self) {
        let mut dropped = 0u64;
        while let Some(cmd) = self.rx.blocking_recv() {
            match cmd {
                Command::Batch(b) => dropped += b.messages.len() as u64,
                Command::Flush(reply) => {
                    let _ = reply.send(Err(RecorderError::Finished {
                        path: self.shared.path.clone(),
                    }));
                }
                Command::Finish(reply) => {
                    let _ = reply.send(Err(RecorderError::Finished {
                        path: self.shared.path.clone(),
                    }));
                }
                #[cfg(test)]
                Command::Abandon(reply) => {
                    let _ = reply.send(());
                }
            }
        }
        if dropped > 0 {
            self.shared
                .dropped_after_close
                .fetch_add(dropped, Ordering::Relaxed);
            tracing::warn!(
                path = %self.shared.path.display(),
                dropped,
                "messages sent after the recording finished were dropped"
            );
        }
    }
}
