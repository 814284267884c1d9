//! The one way the host writes an MCAP recording (`demos.mcap`,
//! `session.mcap`): uncompressed chunks into an [`AtomicFile`], schemas and
//! channels set up from one table per format ([`Channel`]: a topic and its
//! encoding, each topic named once), messages put by topic with a running
//! sequence number, and the metadata record (the completeness marker) written
//! last, before the file replaces its target.
use crate::fsutil::AtomicFile;
use anyhow::{anyhow, Context};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

/// How a channel's messages are encoded.
#[derive(Clone, Copy, Debug)]
pub enum Schema {
    /// A foxglove message type: protobuf, its descriptor as the schema
    /// (`<T as foxglove::Encode>::get_schema`).
    Foxglove(fn() -> Option<foxglove::Schema>),
    /// JSON messages under the JSON schema `schema`, named `name`.
    Json {
        /// The schema's name (`a3rnn.Episode`, …).
        name: &'static str,
        /// The JSON schema.
        schema: &'static str,
    },
}

/// One channel of a recording.
#[derive(Clone, Copy, Debug)]
pub struct Channel {
    /// Its topic.
    pub topic: &'static str,
    /// Its messages' encoding.
    pub schema: Schema,
}

/// An MCAP recording being written (see the module docs); dropped unfinished
/// (an error, a panic), it leaves the target as it was.
pub struct McapOut {
    w: mcap::Writer<BufWriter<AtomicFile>>,
    /// Channel id by topic.
    ids: Vec<(&'static str, u16)>,
    seq: u32,
}

impl McapOut {
    /// Start a recording that will replace `path` when finished: the header,
    /// the schemas (each once, in the order the channels first use them), then
    /// the `channels` in order.
    pub fn create(path: &Path, channels: &[Channel]) -> anyhow::Result<McapOut> {
        let f = AtomicFile::create(path)?;
        // Uncompressed chunks: what every Foxglove version reads, the fastest
        // to write and read, and the readers check their records tile the chunk.
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(BufWriter::new(f))?;
        // All schemas first (each once), then the channels: the record order
        // the writers had before this helper, so their files stay byte for byte.
        let mut schemas: Vec<(String, u16)> = Vec::new();
        let mut channel_schemas = Vec::with_capacity(channels.len());
        for c in channels {
            let (s, message_encoding) = match c.schema {
                Schema::Foxglove(get) => (
                    get().ok_or_else(|| anyhow!("{}: foxglove type without a schema", c.topic))?,
                    "protobuf",
                ),
                Schema::Json { name, schema } => (
                    foxglove::Schema {
                        name: name.into(),
                        encoding: "jsonschema".into(),
                        data: schema.as_bytes().into(),
                    },
                    "json",
                ),
            };
            let schema_id = match schemas.iter().find(|(n, _)| *n == s.name) {
                Some(&(_, id)) => id,
                None => {
                    let id = w.add_schema(&s.name, &s.encoding, &s.data)?;
                    schemas.push((s.name, id));
                    id
                }
            };
            channel_schemas.push((schema_id, message_encoding));
        }
        let none = BTreeMap::new();
        let mut ids = Vec::with_capacity(channels.len());
        for (c, (schema_id, encoding)) in channels.iter().zip(channel_schemas) {
            ids.push((c.topic, w.add_channel(schema_id, c.topic, encoding, &none)?));
        }
        Ok(McapOut { w, ids, seq: 0 })
    }

    /// Write one message on `topic` (one of the recording's channels) at log
    /// and publish time `t` (ns).
    pub fn put(&mut self, topic: &str, t: u64, data: &[u8]) -> anyhow::Result<()> {
        let &(_, channel_id) = self
            .ids
            .iter()
            .find(|(k, _)| *k == topic)
            .with_context(|| format!("internal: {topic} is not a channel of this recording"))?;
        self.seq += 1;
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: self.seq,
                log_time: t,
                publish_time: t,
            },
            data,
        )?;
        Ok(())
    }

    /// Write the metadata record `name`, finish the file and put it in place
    /// of the target.
    pub fn finish(mut self, name: &str, metadata: BTreeMap<String, String>) -> anyhow::Result<()> {
        self.w.write_metadata(&mcap::records::Metadata {
            name: name.into(),
            metadata,
        })?;
        self.w.finish()?;
        let file = self
            .w
            .into_inner()
            .into_inner()
            .map_err(|e| anyhow!("flushing {name}: {}", e.error()))?;
        file.commit()
    }
}
