//! Lenient reading of MCAP files, shared by every tool: a complete file, or one cut off by a
//! crash (no summary or footer, maybe a half-written last chunk).
//!
//! Records are read in file order with the `mcap` crate's sans-io linear reader, which
//! decompresses chunks and hands out the records inside. Reading stops at the first record it
//! cannot parse (for a crashed logger: the chunk that was being written); everything before it
//! is delivered, and [`Scan`] says whether the file was complete or where and why it stopped.
//! Records of the summary section (after Data End) repeat the data section's schemas and
//! channels and are skipped.

use mcap::records::{self, MessageHeader, Record};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::BTreeMap;
use std::path::Path;

/// How a scan ended.
#[derive(Debug, Clone, Default)]
pub struct Scan {
    /// Summary, footer and end magic were all there and read without error.
    pub complete: bool,
    /// Why reading stopped before the end, if it did.
    pub stopped: Option<String>,
    /// A Data End record was seen (the writer finished the data section).
    pub data_end: bool,
}

/// A channel as read from the file.
#[derive(Debug, Clone)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema_id: u16,
    pub schema_name: String,
    pub schema_encoding: String,
    pub metadata: BTreeMap<String, String>,
}

/// One record handed to the caller.
pub enum Rec<'a> {
    Schema {
        id: u16,
        name: &'a str,
        encoding: &'a str,
        data: &'a [u8],
    },
    Channel(&'a ChannelInfo),
    Message {
        channel: &'a ChannelInfo,
        header: &'a MessageHeader,
        data: &'a [u8],
    },
    Metadata(&'a records::Metadata),
}

/// Reads a whole file into memory, with an error naming the file.
pub fn read_file(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))
}

/// Walks every record of `bytes` (an MCAP file's content). `f` may stop the walk with an
/// error, which is returned. A file that does not start with the MCAP magic is an error.
pub fn scan(
    bytes: &[u8],
    mut f: impl FnMut(Rec<'_>) -> Result<(), String>,
) -> Result<Scan, String> {
    if bytes.len() < 8 || &bytes[..8] != mcap::MAGIC {
        return Err("not an MCAP file (the magic bytes at the start are missing)".into());
    }
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(bytes.len())
            .with_validate_chunk_crcs(true),
    );
    let mut rest = bytes;
    let mut scan = Scan::default();
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, ChannelInfo> = BTreeMap::new();
    let mut footer = false;
    let mut messages = 0u64;
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(e) => {
                scan.stopped = Some(describe_stop(&e, messages));
                return Ok(scan);
            }
        };
        let record = match mcap::parse_record(opcode, data) {
            Ok(r) => r,
            Err(e) => {
                scan.stopped = Some(format!(
                    "record with opcode 0x{opcode:02x} after {messages} messages is damaged: {e}"
                ));
                return Ok(scan);
            }
        };
        if scan.data_end {
            if let Record::Footer(_) = record {
                footer = true;
            }
            continue;
        }
        match record {
            Record::Schema { header, data } => {
                schemas.insert(header.id, (header.name.clone(), header.encoding.clone()));
                f(Rec::Schema {
                    id: header.id,
                    name: &header.name,
                    encoding: &header.encoding,
                    data: &data,
                })?;
            }
            Record::Channel(c) => {
                let (schema_name, schema_encoding) =
                    schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let info = ChannelInfo {
                    id: c.id,
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_id: c.schema_id,
                    schema_name,
                    schema_encoding,
                    metadata: c.metadata,
                };
                if let std::collections::btree_map::Entry::Vacant(slot) = channels.entry(info.id) {
                    f(Rec::Channel(&info))?;
                    slot.insert(info);
                }
            }
            Record::Message { header, data } => {
                let Some(channel) = channels.get(&header.channel_id) else {
                    scan.stopped = Some(format!(
                        "message {messages} refers to channel {} that was never defined",
                        header.channel_id
                    ));
                    return Ok(scan);
                };
                messages += 1;
                f(Rec::Message {
                    channel,
                    header: &header,
                    data: &data,
                })?;
            }
            Record::Metadata(m) => f(Rec::Metadata(&m))?,
            Record::DataEnd(_) => scan.data_end = true,
            Record::Footer(_) => footer = true,
            _ => {}
        }
    }
    scan.complete = footer && scan.data_end && scan.stopped.is_none();
    if !scan.complete && scan.stopped.is_none() {
        scan.stopped = Some("the file ends without a footer".into());
    }
    Ok(scan)
}

fn describe_stop(e: &mcap::McapError, messages: u64) -> String {
    match e {
        mcap::McapError::UnexpectedEof => format!(
            "the file is cut off after {messages} readable messages (no footer: \
             the logger did not finish it)"
        ),
        e => format!("unreadable data after {messages} messages: {e}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        assert!(scan(b"hello", |_| Ok(())).is_err());
        assert!(scan(b"", |_| Ok(())).is_err());
        let mut bytes = mcap::MAGIC.to_vec();
        bytes.extend_from_slice(&[0xff; 64]);
        let s = scan(&bytes, |_| Ok(())).unwrap();
        assert!(!s.complete);
        assert!(s.stopped.is_some());
        // A huge claimed record length must not allocate or panic.
        let mut bytes = mcap::MAGIC.to_vec();
        bytes.push(0x05);
        bytes.extend_from_slice(&u64::MAX.to_le_bytes());
        let s = scan(&bytes, |_| Ok(())).unwrap();
        assert!(s.stopped.is_some());
    }
}
