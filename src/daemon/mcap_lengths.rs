//! A length check of an MCAP file before the `mcap` crate reads it.
//!
//! The crate allocates what a length prefix declares before it looks at how
//! many bytes follow: a string, map or array inside a record that claims
//! 4 GiB makes it ask for 4 GiB, from a file of a few hundred bytes (found
//! by the `mcap_record` fuzz target). This walk reads every record's
//! length-prefixed fields (MCAP specification, "Records") and finds the
//! first record, at the top level or inside an uncompressed chunk, whose
//! fields do not fit in it. The reader then reads only the bytes before it,
//! as it reads a file cut short by a crash.

/// The MCAP magic.
const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Where the well-formed part of `bytes` ends, and why: the first record
/// whose declared lengths do not fit, or that the file cuts short (a crash
/// leaves one; the reader learns nothing from a partial chunk, so cutting
/// before it loses nothing); `None` when every record holds together up to
/// the footer.
pub fn first_bad_record(bytes: &[u8]) -> Option<(usize, String)> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return None; // the reader reports a missing magic itself
    }
    walk(bytes, MAGIC.len(), bytes.len(), false).err()
}

/// Walks the complete records in `bytes[start..end]` (`nested`: inside a
/// chunk); stops after the footer at the top level (the end magic follows).
fn walk(bytes: &[u8], start: usize, end: usize, nested: bool) -> Result<(), (usize, String)> {
    let mut at = start;
    let place = if nested { "its chunk" } else { "the file" };
    while at < end {
        // opcode (1) + length (8)
        if end - at < 9 {
            return Err((
                at,
                format!(
                    "{} bytes at byte {at} are no record: {place} ends (cut short)",
                    end - at
                ),
            ));
        }
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("8 bytes"));
        let body = at + 9;
        let room = (end - body) as u64;
        if len > room {
            return Err((
                at,
                format!(
                    "record {op:#04x} at byte {at} declares {len} bytes, {place} has {room} left (cut short)"
                ),
            ));
        }
        let record_end = body + len as usize;
        check_record(bytes, op, body, record_end)
            .map_err(|why| (at, format!("record {op:#04x} at byte {at}: {why}")))?;
        at = record_end;
        if !nested && op == 0x02 {
            return Ok(());
        }
    }
    Ok(())
}

/// A cursor over one record's body: `end` is where the record says it
/// ends, the file may end before.
struct Fields<'a> {
    bytes: &'a [u8],
    at: usize,
    end: usize,
}

impl Fields<'_> {
    fn skip(&mut self, n: u64, what: &str) -> Result<(), String> {
        let room = (self.end - self.at) as u64;
        if n > room {
            return Err(format!(
                "`{what}` declares {n} bytes, {room} remain in the record"
            ));
        }
        self.at += n as usize;
        Ok(())
    }

    fn u32(&mut self, what: &str) -> Result<u32, String> {
        let at = self.at;
        self.skip(4, what)?;
        Ok(u32::from_le_bytes(
            self.bytes[at..at + 4].try_into().expect("4 bytes"),
        ))
    }

    fn u64(&mut self, what: &str) -> Result<u64, String> {
        let at = self.at;
        self.skip(8, what)?;
        Ok(u64::from_le_bytes(
            self.bytes[at..at + 8].try_into().expect("8 bytes"),
        ))
    }

    /// A u32 length and that many bytes; returns where they start.
    fn prefixed(&mut self, what: &str) -> Result<(usize, usize), String> {
        let n = self.u32(what)?;
        let start = self.at;
        self.skip(u64::from(n), what)?;
        Ok((start, n as usize))
    }

    /// A map whose entries are read by `entry`.
    fn map(
        &mut self,
        what: &str,
        entry: fn(&mut Fields) -> Result<(), String>,
    ) -> Result<(), String> {
        let (start, n) = self.prefixed(what)?;
        let mut inner = Fields {
            bytes: self.bytes,
            at: start,
            end: start + n,
        };
        while inner.at < inner.end {
            entry(&mut inner)?;
        }
        Ok(())
    }
}

fn string_pair(f: &mut Fields) -> Result<(), String> {
    f.prefixed("map key")?;
    f.prefixed("map value")?;
    Ok(())
}

fn int_pair(f: &mut Fields) -> Result<(), String> {
    f.skip(2 + 8, "map entry")
}

fn check_record(bytes: &[u8], op: u8, body: usize, end: usize) -> Result<(), String> {
    let mut f = Fields {
        bytes,
        at: body,
        end,
    };
    match op {
        // Header: profile, library.
        0x01 => {
            f.prefixed("profile")?;
            f.prefixed("library")?;
        }
        // Schema: id, name, encoding, data.
        0x03 => {
            f.skip(2, "id")?;
            f.prefixed("name")?;
            f.prefixed("encoding")?;
            f.prefixed("data")?;
        }
        // Channel: id, schema id, topic, message encoding, metadata.
        0x04 => {
            f.skip(4, "ids")?;
            f.prefixed("topic")?;
            f.prefixed("message_encoding")?;
            f.map("metadata", string_pair)?;
        }
        // Chunk: times, uncompressed size and CRC, compression, records.
        0x06 => {
            f.skip(16, "times")?;
            let uncompressed = f.u64("uncompressed_size")?;
            f.skip(4, "uncompressed_crc")?;
            let (_, clen) = f.prefixed("compression")?;
            let records = f.u64("records length")?;
            let room = (f.end - f.at) as u64;
            if records > room {
                return Err(format!("records declare {records} bytes, {room} remain"));
            }
            if clen != 0 {
                return Err("a compressed chunk: not written by wrenchpilot".into());
            }
            if uncompressed != records {
                return Err(format!(
                    "uncompressed chunk of {records} bytes declares {uncompressed}"
                ));
            }
            let start = f.at;
            walk(bytes, start, start + records as usize, true)
                .map_err(|(_, why)| format!("inside the chunk: {why}"))?;
        }
        // Message index: channel id, (time, offset) array.
        0x07 => {
            f.skip(2, "channel_id")?;
            let (_, n) = f.prefixed("records")?;
            if n % 16 != 0 {
                return Err(format!("index array of {n} bytes is not whole entries"));
            }
        }
        // Chunk index.
        0x08 => {
            f.skip(32, "times and offsets")?;
            f.map("message_index_offsets", int_pair)?;
            f.skip(8, "message_index_length")?;
            f.prefixed("compression")?;
            f.skip(16, "sizes")?;
        }
        // Attachment: times, name, media type, data, crc.
        0x09 => {
            f.skip(16, "times")?;
            f.prefixed("name")?;
            f.prefixed("media_type")?;
            let n = f.u64("data length")?;
            f.skip(n, "data")?;
            f.skip(4, "crc")?;
        }
        // Attachment index.
        0x0A => {
            f.skip(40, "offsets, times, size")?;
            f.prefixed("name")?;
            f.prefixed("media_type")?;
        }
        // Statistics.
        0x0B => {
            f.skip(8 + 2 + 16 + 16, "counts and times")?;
            f.map("channel_message_counts", int_pair)?;
        }
        // Metadata: name, map.
        0x0C => {
            f.prefixed("name")?;
            f.map("metadata", string_pair)?;
        }
        // Metadata index: offset, length, name.
        0x0D => {
            f.skip(16, "offset and length")?;
            f.prefixed("name")?;
        }
        // Footer, message, summary offset, data end, unknown: fixed or
        // skipped whole by the reader.
        _ => {}
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(op: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![op];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn string(s: &[u8]) -> Vec<u8> {
        let mut v = (s.len() as u32).to_le_bytes().to_vec();
        v.extend_from_slice(s);
        v
    }

    #[test]
    fn consistent_records_pass_and_a_string_longer_than_its_record_is_found() {
        let mut file = MAGIC.to_vec();
        let header = [string(b"wp"), string(b"lib")].concat();
        file.extend(record(0x01, &header));
        let good_len = file.len();
        assert_eq!(first_bad_record(&file), None);
        // A channel whose topic claims 4 GiB.
        let mut channel = vec![1, 0, 1, 0];
        channel.extend_from_slice(&u32::MAX.to_le_bytes());
        channel.extend_from_slice(b"x");
        file.extend(record(0x04, &channel));
        let (at, why) = first_bad_record(&file).unwrap();
        assert_eq!(at, good_len);
        assert!(why.contains("topic"), "{why}");
        // A record cut short at the end (a crash) is cut before, whatever
        // length it declares; a footer ends the walk (the end magic follows).
        let mut cut = MAGIC.to_vec();
        cut.extend(record(0x01, &header));
        cut.truncate(cut.len() - 2);
        let (at, why) = first_bad_record(&cut).unwrap();
        assert_eq!(at, MAGIC.len());
        assert!(why.contains("cut short"), "{why}");
        let mut huge = MAGIC.to_vec();
        huge.push(0x05);
        huge.extend_from_slice(&u64::MAX.to_le_bytes());
        huge.extend_from_slice(b"abc");
        assert_eq!(first_bad_record(&huge).unwrap().0, MAGIC.len());
        let mut done = MAGIC.to_vec();
        done.extend(record(0x01, &header));
        done.extend(record(0x02, &[0; 20]));
        done.extend_from_slice(MAGIC);
        assert_eq!(first_bad_record(&done), None);
        // Inside a chunk.
        let inner = record(0x04, &channel);
        let mut chunk = vec![0u8; 16];
        chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&[0; 4]);
        chunk.extend(string(b""));
        chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
        chunk.extend(inner);
        let mut file = MAGIC.to_vec();
        file.extend(record(0x06, &chunk));
        let (at, why) = first_bad_record(&file).unwrap();
        assert_eq!(at, MAGIC.len());
        assert!(why.contains("inside the chunk"), "{why}");
    }
}
