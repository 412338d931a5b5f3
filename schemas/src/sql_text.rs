//! The stage and state enums as text columns of the coordinator's database, through sqlx's
//! Any driver (SQLite or PostgreSQL): written as their `as_str`, read back through `FromStr`,
//! so a stored value the enum does not know fails to decode with the enum's own message.

use crate::stage::{Protocol, Stage};
use crate::state::{JobState, RunState};
use sqlx::any::{Any, AnyTypeInfo, AnyValueRef};
use sqlx::encode::IsNull;
use sqlx::error::BoxDynError;
use sqlx::{Database, Decode, Encode, Type};

macro_rules! text_column {
    ($enum:ty) => {
        impl Type<Any> for $enum {
            fn type_info() -> AnyTypeInfo {
                <&str as Type<Any>>::type_info()
            }

            fn compatible(ty: &AnyTypeInfo) -> bool {
                <&str as Type<Any>>::compatible(ty)
            }
        }

        impl<'q> Encode<'q, Any> for $enum {
            fn encode_by_ref(
                &self,
                buf: &mut <Any as Database>::ArgumentBuffer,
            ) -> Result<IsNull, BoxDynError> {
                <&str as Encode<'q, Any>>::encode(self.as_str(), buf)
            }
        }

        impl<'r> Decode<'r, Any> for $enum {
            fn decode(value: AnyValueRef<'r>) -> Result<Self, BoxDynError> {
                let text = <&str as Decode<'r, Any>>::decode(value)?;
                Ok(text.parse::<$enum>()?)
            }
        }
    };
}

text_column!(Stage);
text_column!(JobState);
text_column!(RunState);
text_column!(Protocol);
