//! Fixed-length arrays in input files, read exactly: serde's arrays (and
//! the TOML reader) take the first N numbers of a longer list and drop the
//! rest, so a 9-value inertia or a 4-value position would load silently.
//! Use with `#[serde(deserialize_with = "crate::exact_array::exact")]` (or
//! `exact_opt` for an optional field, with `default`).

use serde::de::{Deserialize, Deserializer, Error};

/// Exactly `N` numbers.
pub fn exact<'de, D: Deserializer<'de>, const N: usize>(d: D) -> Result<[f64; N], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    let n = v.len();
    v.try_into()
        .map_err(|_| D::Error::invalid_length(n, &format!("exactly {N} numbers").as_str()))
}

/// Absent, or exactly `N` numbers.
pub fn exact_opt<'de, D: Deserializer<'de>, const N: usize>(
    d: D,
) -> Result<Option<[f64; N]>, D::Error> {
    match Option::<Vec<f64>>::deserialize(d)? {
        None => Ok(None),
        Some(v) => {
            let n = v.len();
            v.try_into()
                .map(Some)
                .map_err(|_| D::Error::invalid_length(n, &format!("exactly {N} numbers").as_str()))
        }
    }
}

#[cfg(test)]
mod tests {
    #[derive(serde::Deserialize, Debug)]
    struct T {
        #[serde(deserialize_with = "super::exact")]
        p: [f64; 3],
        #[serde(default, deserialize_with = "super::exact_opt")]
        q: Option<[f64; 2]>,
    }

    #[test]
    fn longer_or_shorter_lists_are_refused_with_their_length() {
        let t: T = toml::from_str("p = [1, 2, 3]\nq = [4, 5]").unwrap();
        assert_eq!((t.p, t.q), ([1.0, 2.0, 3.0], Some([4.0, 5.0])));
        let t: T = toml::from_str("p = [1, 2, 3]").unwrap();
        assert_eq!(t.q, None);
        for bad in [
            "p = [1, 2, 3, 4]",
            "p = [1, 2]",
            "p = [1, 2, 3]\nq = [1, 2, 3]",
        ] {
            let e = toml::from_str::<T>(bad).unwrap_err().to_string();
            assert!(e.contains("exactly"), "{bad}: {e}");
        }
    }
}
