//! Paging of the lists clients read (ListSkills, ListTasks): one page size rule and one
//! token rule. A page holds items named after the token, in name order; its token is the
//! last name when more follow.

use super::error::ServiceResult;
use super::names::check_optional_name;

/// Page size when a request names none, and the most one page holds.
pub const DEFAULT_PAGE_SIZE: usize = 100;
pub const MAX_PAGE_SIZE: usize = 1000;

/// Which page a client asks for.
#[derive(Clone, Copy, Debug)]
pub struct Page<'a> {
    /// Items named after this (empty: from the first).
    pub after: &'a str,
    pub limit: usize,
}

impl Page<'_> {
    /// A request's `page_size` (0: the default, at most [`MAX_PAGE_SIZE`]) and `page_token`
    /// (a name, or empty).
    pub fn new(page_size: u32, page_token: &str) -> ServiceResult<Page<'_>> {
        check_optional_name("page_token", page_token)?;
        let limit = if page_size == 0 {
            DEFAULT_PAGE_SIZE
        } else {
            (page_size as usize).min(MAX_PAGE_SIZE)
        };
        Ok(Page {
            after: page_token,
            limit,
        })
    }

    /// The page of `items` (named after `after`, in name order): at most `limit` of them,
    /// and the next page's token when more follow.
    pub(super) fn take<T>(
        &self,
        items: impl IntoIterator<Item = ServiceResult<T>>,
        name: impl Fn(&T) -> &str,
    ) -> ServiceResult<(Vec<T>, Option<String>)> {
        let mut out = Vec::new();
        for item in items {
            let item = item?;
            if out.len() == self.limit {
                let next = out.last().map(|r| name(r).to_string());
                return Ok((out, next));
            }
            out.push(item);
        }
        Ok((out, None))
    }
}
