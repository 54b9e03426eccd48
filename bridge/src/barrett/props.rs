//! Puck property ids as data: one table per firmware range, looked up by
//! name, so a firmware whose ids differ is a new table, not edits spread
//! through the code.

/// A property, by its id in the table of the puck's firmware.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Property {
    pub name: &'static str,
    id: u8,
}

impl Property {
    pub fn id(self) -> u8 {
        self.id
    }
}

/// The ids of one firmware range.
#[derive(Debug)]
pub struct PropertyTable {
    /// Lowest firmware version (the VERS property) the table is for.
    pub min_firmware: u32,
    pub entries: &'static [(&'static str, u8)],
}

/// Motor pucks, firmware 145 and later (libbarrett's table for these
/// versions; ../shared/facts/barrett-bh8-282.md).
pub const MOTOR_FW_145: PropertyTable = PropertyTable {
    min_firmware: 145,
    entries: &[
        ("VERS", 0),
        ("ROLE", 1),
        ("SN", 2),
        ("ID", 3),
        ("ERROR", 4),
        ("STAT", 5),
        ("ADDR", 6),
        ("MODE", 8),
        ("TEMP", 9),
        ("PTEMP", 10),
        ("OTEMP", 11),
        ("SG", 25),
        ("CMD", 29),
        ("T", 42),
        ("MT", 43),
        ("V", 44),
        ("MV", 45),
        ("P", 48),
        ("DP", 50),
        // M: move to this motor position (a trapezoidal move). Not in
        // ../shared/facts; the id is the one public Barrett host code
        // uses for these pucks, to be checked on a real hand.
        ("M", 58),
        ("E", 52),
        ("OT", 54),
        ("CT", 56),
        ("CTS", 68),
        ("HSG", 71),
        ("LSG", 72),
        ("HOLD", 77),
        ("TSTOP", 78),
        ("IPNM", 86),
        ("HALLS", 87),
        ("JP", 96),
        ("TACT", 106),
        ("TACTID", 107),
    ],
};

/// Every known table, newest first.
pub const TABLES: [&PropertyTable; 1] = [&MOTOR_FW_145];

/// Values of the STAT property: a puck answers only once set to READY.
pub mod stat {
    pub const RESET: i32 = 0;
    pub const READY: i32 = 2;
}

/// Values of the CMD property.
pub mod cmd {
    pub const HI: i32 = 13;
    pub const CLOSE: i32 = 18;
    pub const OPEN: i32 = 20;
}

/// Values of the TACT property.
pub mod tact {
    pub const NONE: i32 = 0;
    pub const TOP10: i32 = 1;
    pub const FULL: i32 = 2;
    pub const TARE: i32 = 3;
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PropError {
    #[error("puck firmware {0} is older than every known property table (the oldest is for {1})")]
    Firmware(u32, u32),
    #[error("property {0} is not in the table for firmware >= {1}")]
    Unknown(String, u32),
}

impl PropertyTable {
    /// The table for a puck reporting firmware `version`.
    pub fn for_firmware(version: u32) -> Result<&'static PropertyTable, PropError> {
        TABLES
            .iter()
            .copied()
            .find(|t| version >= t.min_firmware)
            .ok_or_else(|| {
                PropError::Firmware(
                    version,
                    TABLES.iter().map(|t| t.min_firmware).min().unwrap_or(0),
                )
            })
    }

    pub fn get(&'static self, name: &str) -> Result<Property, PropError> {
        self.entries
            .iter()
            .find(|(n, _)| *n == name)
            .map(|&(name, id)| Property { name, id })
            .ok_or_else(|| PropError::Unknown(name.to_string(), self.min_firmware))
    }

    /// The name of property `id`, if the table has it.
    pub fn name_of(&'static self, id: u8) -> Option<&'static str> {
        self.entries.iter().find(|(_, i)| *i == id).map(|(n, _)| *n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_holds_the_documented_ids() {
        let t = PropertyTable::for_firmware(180).unwrap();
        for (name, id) in [
            ("VERS", 0),
            ("SG", 25),
            ("CMD", 29),
            ("P", 48),
            ("M", 58),
            ("JP", 96),
            ("TACT", 106),
        ] {
            assert_eq!(t.get(name).unwrap().id(), id, "{name}");
            assert_eq!(t.name_of(id), Some(name));
        }
        // Ids and names are each used once.
        let mut ids: Vec<u8> = t.entries.iter().map(|e| e.1).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), t.entries.len());
    }

    #[test]
    fn unknown_firmware_and_names_are_named() {
        let e = PropertyTable::for_firmware(100).unwrap_err().to_string();
        assert!(e.contains("firmware 100") && e.contains("145"), "{e}");
        let e = MOTOR_FW_145.get("WARP").unwrap_err().to_string();
        assert!(e.contains("WARP"), "{e}");
    }
}
