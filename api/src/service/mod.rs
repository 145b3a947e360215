//! The service layer: what each request does, behind the HTTP handlers. A handler in
//! [`crate::routes`] parses its request, calls one function here and renders the answer;
//! the functions here speak in the service's records and [`crate::error::ApiError`], and
//! know nothing of HTTP bodies, headers or status codes beyond the error they return.
//!
//! One module per resource: [`trials`], [`studies`], [`calibrations`], [`health`], [`results`] (the parts of
//! a stored result, parsed once per completed study by [`result_cache`]) and [`traces`] (per-sample filter runs recomputed for plots).

pub(crate) mod calibrations;
pub(crate) mod health;
pub(crate) mod result_cache;
pub(crate) mod results;
pub(crate) mod studies;
pub(crate) mod traces;
pub(crate) mod trials;

/// A page of a list: at most `limit` items, from the `offset`-th (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Page {
    pub limit: usize,
    pub offset: usize,
}

/// One page of a list and the length of the whole list.
#[derive(Debug)]
pub(crate) struct Paged<T> {
    pub items: Vec<T>,
    pub total: usize,
}

impl Page {
    /// This page of `all`.
    pub(crate) fn of<T>(self, all: Vec<T>) -> Paged<T> {
        let total = all.len();
        let items = all.into_iter().skip(self.offset).take(self.limit).collect();
        Paged { items, total }
    }
}

#[cfg(test)]
mod tests {
    use super::Page;

    #[test]
    fn a_page_is_a_window_of_the_list() {
        let all: Vec<u32> = (0..10).collect();
        let page = Page { limit: 4, offset: 8 }.of(all.clone());
        assert_eq!((page.items, page.total), (vec![8, 9], 10));
        let page = Page { limit: 3, offset: 20 }.of(all.clone());
        assert_eq!((page.items, page.total), (vec![], 10));
        let pages: Vec<u32> = (0..4).flat_map(|i| Page { limit: 3, offset: 3 * i }.of(all.clone()).items).collect();
        assert_eq!(pages, all, "consecutive pages cover the list once, in order");
    }
}
